"""The intent dataset: simulated participants doing the picking task (the twin's worker model and tracking
noise, a phantom robot; no physics, no rendering) in; 150 ms frames of per-hand features and area labels
out, as one ``.npz`` file (``hrcell intent dataset``).

File format ``hrcell-intent-dataset/1`` (``save_dataset`` / ``load_dataset``), T frames:

* ``features`` float32 (T, 2, 12): per hand (0 left, 1 right) the xyz of shoulder_left, shoulder_right,
  elbow_h, wrist_h as the tracker reported them, metres, world frame, not normalised (NaN only where a
  recording lacked the joint);
* ``labels`` int8 (T, 2): the class (index into ``INTENT_AREAS``: A B C D E) of the reported wrist;
* ``valid`` bool (T, 2): all four joints of that hand tracked (not inferred by the tracker);
* ``segment`` int32 (T,): frames of one continuous stream share an id; windows never cross one;
* ``participant`` uint64 (T,): the participant's seed (``twin.worker.Participant.seed``; a 64-bit
  unsigned number, hence not int64), or the body id for a recording;
* ``time_s`` float64 (T,): the frame's time, s, from the start of its participant's session (twin) or
  of the recording;
* ``true_labels`` int8 (T, 2), twin datasets only: the class of the true (noise-free) wrist;
* ``meta``: a JSON string: format, period_s, layout, areas, hands, feature_joints, source ("twin" or
  "recording:<path>"), and for the twin the generator settings (split, population seed, participant
  indices and seeds, seed, frames and simulated duration per participant, worker rate, tracking and
  phantom-robot parameters) and per-participant statistics.

How a session is simulated (``simulate_session``), per participant: the worker (``twin.worker.Worker``)
stands where the twin puts it and is stepped at ``worker_hz`` (30 Hz, the twin's body-tracking rate); each
step its true joints go through ``TrackingNoise`` exactly as ``services.twin.core.TwinCore._skeleton``
does (the twin's camera pose, dt = 1/30 s, no occlusion mask). The dataset keeps, every 150 ms, the newest
tracker frame at or before the tick -- the rule ``services.intent.convert`` applies to a recorded stream
and what a live reader of the 30 Hz stream holds -- so consecutive kept frames are 133 or 167 ms apart
(150 ms on average) and ``time_s`` says exactly when each was taken. A run: 10 apples at random in the
collaborative areas (``Layout.random_points`` over A, BL, BR, C, like the twin's scene); the worker
picks into its buffer; a ``PhantomRobot`` takes apples from each arm's areas into its 3-place buffer.
When an arm's buffer is full while apples wait in its areas, or when every apple of the run is in a
buffer, the worker is asked to press reset (``LayoutView.robot_buffers_full``); a press empties the
robot's buffers (HIP §IV.A: the reset button tells the robot "that the buffers have been emptied"; the
apples leave the cell, where the twin's ``_empty_robot_buffers`` puts them back on the bench), and a
press at the end of a run starts the next one with 10 new apples. One participant's session is one
continuous segment: the worker moves on from where it is, as a person would.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.layout import PICKING_V1, Layout
from proto.intent import INTENT_AREAS
from services.intent.features import (
    FEATURE_JOINTS,
    FUTURE,
    HANDS,
    N_FEATURES,
    PAST,
    PERIOD_S,
    area_labels,
    hand_features,
    window_starts,
    windows,
    wrist_index,
)
from twin.camera_config import CameraConfig
from twin.worker import LayoutView, Participant, TrackingNoise, TrackingNoiseParams, Worker, population
from twin.worker.body import JOINT_INDEX

FORMAT = "hrcell-intent-dataset/1"
TRAIN_POPULATION_SEED = 1
"""Population seed of the training participants."""
EVAL_POPULATION_SEED = 0
"""Population seed of the evaluation participants: the twin's own (``TwinCore.participant`` takes
participant ``participant_seed`` of ``population(n, seed=0)``), so evaluation participant i is the twin
with ``participant_seed=i``."""
assert TRAIN_POPULATION_SEED != EVAL_POPULATION_SEED
DEFAULT_PARTICIPANTS = {"train": 10, "eval": 16}
DEFAULT_FRAMES_PER_PARTICIPANT = 7400
"""7,400 frames of 150 ms = 18.5 simulated minutes; 10 participants give HIP's 74,000 frames."""
QUICK = {"participants": 3, "frames_per_participant": 600}
APPLES_PER_RUN = 10
APPLE_RADIUS_M = 0.02
"""The twin's apple (``twin.scenes.picking.APPLE_RADIUS_M``; not imported, that module needs SAPIEN)."""
WORKER_HZ = 30.0
"""The twin's body-tracking rate (``services.twin.config.Config.skeleton_hz``)."""


# --------------------------------------------------------------------------------------------------
# Participants


def _participants(split: str, n: int) -> list[Participant]:
    if split not in DEFAULT_PARTICIPANTS:
        raise ValueError(f"split must be 'train' or 'eval', got {split!r}")
    seeds = {"train": TRAIN_POPULATION_SEED, "eval": EVAL_POPULATION_SEED}
    other = "eval" if split == "train" else "train"
    people = population(n, seeds[split])
    others = population(max(n, DEFAULT_PARTICIPANTS[other]), seeds[other])
    assert not {p.seed for p in people} & {p.seed for p in others}, "training and evaluation people overlap"
    return people


def train_participants(n: int = DEFAULT_PARTICIPANTS["train"]) -> list[Participant]:
    """The first ``n`` training participants (``population(n, TRAIN_POPULATION_SEED)``)."""
    return _participants("train", n)


def eval_participants(n: int = DEFAULT_PARTICIPANTS["eval"]) -> list[Participant]:
    """The first ``n`` evaluation participants (``population(n, EVAL_POPULATION_SEED)``); none of them
    is a training participant."""
    return _participants("eval", n)


# --------------------------------------------------------------------------------------------------
# The dataset


@dataclass(frozen=True)
class HandData:
    """One hand's columns of an ``IntentDataset`` (views, not copies)."""

    hand: str
    features: np.ndarray
    """(T, 12) float32, m."""
    labels: np.ndarray
    """(T,) int8 class indices."""
    valid: np.ndarray
    segment: np.ndarray
    participant: np.ndarray
    time_s: np.ndarray
    true_labels: np.ndarray | None = None

    def windows(self, past: int = PAST, future: int = FUTURE, stride: int = 1):
        """``features.windows`` of this hand: (X (M, past, 12), Y (M, future), current (M,))."""
        return windows(self.features, self.labels, self.segment, past, future, valid=self.valid, stride=stride)

    def window_starts(self, past: int = PAST, future: int = FUTURE, stride: int = 1) -> np.ndarray:
        return window_starts(self.segment, self.valid, past, future, stride)


@dataclass
class IntentDataset:
    """Frames of the intent dataset; the arrays and their dtypes are the file's (module docstring)."""

    features: np.ndarray
    labels: np.ndarray
    valid: np.ndarray
    segment: np.ndarray
    participant: np.ndarray
    time_s: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    true_labels: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.features = np.asarray(self.features, dtype=np.float32)
        self.labels = np.asarray(self.labels, dtype=np.int8)
        self.valid = np.asarray(self.valid, dtype=bool)
        self.segment = np.asarray(self.segment, dtype=np.int32)
        self.participant = np.asarray(self.participant, dtype=np.uint64)
        self.time_s = np.asarray(self.time_s, dtype=np.float64)
        if self.true_labels is not None:
            self.true_labels = np.asarray(self.true_labels, dtype=np.int8)
        n = self.features.shape[0] if self.features.ndim else -1
        want = {"features": (n, len(HANDS), N_FEATURES), "labels": (n, len(HANDS)), "valid": (n, len(HANDS)),
                "segment": (n,), "participant": (n,), "time_s": (n,)}
        if self.true_labels is not None:
            want["true_labels"] = (n, len(HANDS))
        for name, shape in want.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"{name} must be {shape}, got {getattr(self, name).shape}")
        if n and ((self.labels < 0) | (self.labels >= len(INTENT_AREAS))).any():
            raise ValueError(f"labels must be class indices 0..{len(INTENT_AREAS) - 1}")

    def __len__(self) -> int:
        return int(self.features.shape[0])

    def hand(self, hand: str) -> HandData:
        """The columns of one hand ("left" or "right")."""
        if hand not in HANDS:
            raise ValueError(f"hand must be 'left' or 'right', got {hand!r}")
        k = HANDS.index(hand)
        return HandData(hand, self.features[:, k], self.labels[:, k], self.valid[:, k], self.segment,
                        self.participant, self.time_s, None if self.true_labels is None else self.true_labels[:, k])

    def label_counts(self) -> dict[str, dict[str, int]]:
        """Frames per class, per hand: ``{"left": {"A": n, ...}, "right": {...}}``."""
        return {h: {a: int((self.labels[:, k] == i).sum()) for i, a in enumerate(INTENT_AREAS)}
                for k, h in enumerate(HANDS)}


def concatenate(parts: Sequence[IntentDataset], meta: dict[str, Any]) -> IntentDataset:
    """Datasets one after the other, segment ids renumbered so that no two parts share one."""
    if not parts:
        raise ValueError("nothing to concatenate")
    segments, offset = [], 0
    for p in parts:
        if len(p):
            _, renumbered = np.unique(p.segment, return_inverse=True)
            segments.append(renumbered + offset)
            offset += int(renumbered.max()) + 1
        else:
            segments.append(np.zeros(0, np.int32))
    truth = [p.true_labels for p in parts]
    return IntentDataset(
        features=np.concatenate([p.features for p in parts]),
        labels=np.concatenate([p.labels for p in parts]),
        valid=np.concatenate([p.valid for p in parts]),
        segment=np.concatenate(segments),
        participant=np.concatenate([p.participant for p in parts]),
        time_s=np.concatenate([p.time_s for p in parts]),
        meta=meta,
        true_labels=None if any(t is None for t in truth) else np.concatenate(truth),
    )


def base_meta(layout: Layout, source: str) -> dict[str, Any]:
    """The meta fields every dataset carries."""
    return {"format": FORMAT, "period_s": PERIOD_S, "layout": layout.name, "areas": list(INTENT_AREAS),
            "hands": list(HANDS), "feature_joints": {h: list(j) for h, j in FEATURE_JOINTS.items()},
            "source": source}


def save_dataset(ds: IntentDataset, path: str | os.PathLike[str]) -> Path:
    """Write ``ds`` as an uncompressed ``.npz`` (atomically: a temporary file, then renamed)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    arrays = {"features": ds.features, "labels": ds.labels, "valid": ds.valid, "segment": ds.segment,
              "participant": ds.participant, "time_s": ds.time_s, "meta": np.array(json.dumps(ds.meta))}
    if ds.true_labels is not None:
        arrays["true_labels"] = ds.true_labels
    tmp = p.with_name(p.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
    tmp.replace(p)
    return p


def load_dataset(path: str | os.PathLike[str]) -> IntentDataset:
    """Read a file ``save_dataset`` wrote; refuses another format."""
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        if meta.get("format") != FORMAT:
            raise ValueError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
        return IntentDataset(
            features=z["features"], labels=z["labels"], valid=z["valid"], segment=z["segment"],
            participant=z["participant"], time_s=z["time_s"], meta=meta,
            true_labels=z["true_labels"] if "true_labels" in z.files else None,
        )


# --------------------------------------------------------------------------------------------------
# The phantom robot


@dataclass(frozen=True)
class PhantomRobot:
    """A stand-in for the robot's arms: each takes apples from its own areas (``Layout.arm_areas``) into
    its buffer, at a human-like industrial pace, so that apples vanish from under the worker's hand and
    the buffers fill and call for the reset button as in the real task. Times in seconds."""

    approach_s: tuple[float, float] = (1.2, 2.4)
    """From choosing an apple to closing the gripper on it, drawn uniformly per pick (the apple leaves
    the bench at the end)."""
    place_s: tuple[float, float] = (1.6, 3.0)
    """From the grasp to the apple lying in the buffer and the arm ready again, drawn per pick."""
    start_delay_s: tuple[float, float] = (0.0, 1.0)
    """Each arm's delay after a run starts before its first pick."""
    keep_away_m: float = 0.15
    """The gripper does not close on an apple while a worker wrist or hand joint is this close to it:
    the arm waits (a safety stop) and tries again."""


class _PhantomArm:
    def __init__(self, name: str, areas: tuple[str, ...], capacity: int):
        self.name, self.areas, self.capacity = name, areas, capacity
        self.count = 0
        self.state = "wait"  # wait -> approach -> place -> wait
        self.until = 0.0
        self.target: str | None = None


# --------------------------------------------------------------------------------------------------
# One participant's session


@dataclass
class _Bench:
    """The apples of the cell: on the bench (what the worker may pick), in hands or grippers, in buffers."""

    layout: Layout
    rng: np.random.Generator
    apples: dict[str, np.ndarray] = field(default_factory=dict)
    next_id: int = 1
    run_open: bool = True

    @property
    def areas(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.layout.collaborative_areas())

    def place(self, n: int) -> None:
        for p in self.layout.random_points(self.areas, n, self.rng, object_radius_m=APPLE_RADIUS_M):
            self.apples[str(self.next_id)] = np.asarray(p, float)
            self.next_id += 1

    def in_areas(self, areas: tuple[str, ...]) -> list[str]:
        return [i for i in sorted(self.apples, key=int) if self.layout.task_area_of(self.apples[i]) in areas]


def _session_seeds(seed: int, participant: Participant) -> tuple[int, np.random.SeedSequence, np.random.Generator]:
    """(worker seed, tracker seed, rng of apples and robot) of one session: independent of the order
    and number of participants, so a dataset does not depend on how it was split across processes."""
    worker_ss, tracker_ss, cell_ss = np.random.SeedSequence([int(seed), int(participant.seed)]).spawn(3)
    return int(worker_ss.generate_state(1)[0]), tracker_ss, np.random.default_rng(cell_ss)


def simulate_session(participant: Participant, frames: int, seed: int = 0, *, layout: Layout = PICKING_V1,
                     robot: PhantomRobot = PhantomRobot(), worker_hz: float = WORKER_HZ,
                     camera: CameraConfig | None = None) -> tuple[IntentDataset, dict[str, Any]]:
    """``frames`` 150 ms frames of one participant doing the picking task (one segment, id 0), and the
    session's statistics (runs, picks by the worker and the robot, reset presses, simulated seconds)."""
    if frames < 0:
        raise ValueError(f"frames must be >= 0, got {frames}")
    if not worker_hz * PERIOD_S >= 1.0:
        raise ValueError(f"worker_hz must give at least one frame per {PERIOD_S} s, got {worker_hz}")
    camera = camera or CameraConfig()
    worker_seed, tracker_seed, rng = _session_seeds(seed, participant)
    bench = _Bench(layout, rng)
    arms = {a: _PhantomArm(a, tuple(areas), len(layout.robot_buffers[a])) for a, areas in layout.arm_areas.items()}
    stats = {"runs": 1, "worker_picks": 0, "robot_picks": 0, "resets": 0, "robot_waits": 0}
    press_wanted = False

    def start_run(t: float) -> None:
        bench.place(APPLES_PER_RUN)
        bench.run_open = True
        for arm in arms.values():
            arm.count, arm.state, arm.target = 0, "wait", None
            arm.until = t + float(rng.uniform(*robot.start_delay_s))

    start_run(0.0)
    view = LayoutView(
        stand_position=(layout.worker_stand_xy_m[0], layout.worker_stand_xy_m[1], 0.0),
        buffer_position=layout.worker_buffer,
        reset_button_position=(layout.reset_button[0], layout.reset_button[1], layout.table_height_m + 0.03),
        apples=lambda: bench.apples,
        robot_buffers_full=lambda: press_wanted,
        table_height_m=layout.table_height_m,
        object_radius_m=APPLE_RADIUS_M,
    )
    worker = Worker(participant, view, seed=worker_seed)
    eye = np.asarray(camera.eye_m, float)
    tracker = TrackingNoise(eye, np.asarray(camera.target_m, float) - eye, seed=tracker_seed)
    hand_rows = [JOINT_INDEX[f"{part}_{h}"] for h in HANDS for part in ("wrist", "hand")]
    feature_rows = {h: [JOINT_INDEX[j] for j in FEATURE_JOINTS[h]] for h in HANDS}

    reported = np.zeros((frames, len(JOINT_INDEX), 3))
    tracked = np.zeros((frames, len(JOINT_INDEX)), bool)
    true_wrists = np.zeros((frames, len(HANDS), 3))
    times = np.zeros(frames)
    dt = 1.0 / worker_hz
    step, kept = 0, 0
    while kept < frames:
        step += 1
        state = worker.step(dt)
        t = step * dt
        seen = tracker.observe(state.joints, dt)
        for e in state.events:
            if e.kind == "grasped":
                bench.apples.pop(e.object_id, None)
            elif e.kind == "released":
                stats["worker_picks"] += 1
            elif e.kind == "pressed_reset":
                stats["resets"] += 1
                press_wanted = False
                for arm in arms.values():  # the worker has emptied the robot's buffers
                    arm.count = 0
                if not bench.run_open:
                    stats["runs"] += 1
                    start_run(t)
        hands_xyz = state.joints[hand_rows]
        for arm in arms.values():
            if arm.state == "wait" and t >= arm.until and arm.count < arm.capacity:
                choices = bench.in_areas(arm.areas)
                if choices:
                    arm.target = choices[int(rng.integers(len(choices)))]
                    arm.state, arm.until = "approach", t + float(rng.uniform(*robot.approach_s))
            elif arm.state == "approach" and t >= arm.until:
                if arm.target not in bench.apples:  # the worker took it: choose again at once
                    arm.state, arm.target = "wait", None
                elif np.linalg.norm(hands_xyz - bench.apples[arm.target], axis=1).min() < robot.keep_away_m:
                    stats["robot_waits"] += 1
                    arm.until = t + 0.2
                else:
                    del bench.apples[arm.target]
                    arm.state, arm.until = "place", t + float(rng.uniform(*robot.place_s))
            elif arm.state == "place" and t >= arm.until:
                arm.count += 1
                stats["robot_picks"] += 1
                arm.state, arm.target, arm.until = "wait", None, t
        carrying = bool(state.held) or any(arm.state == "place" for arm in arms.values())
        if bench.run_open and not bench.apples and not carrying:
            bench.run_open = False  # every apple is in a buffer: the operator clears up and presses reset
        stuck = any(arm.count >= arm.capacity and bench.in_areas(arm.areas) for arm in arms.values())
        press_wanted = press_wanted or not bench.run_open or stuck
        # Keep the newest frame at or before each 150 ms tick (ticks from the first frame, t = dt): this
        # frame is it for every tick before the next frame, at t + dt.
        while kept < frames and dt + kept * PERIOD_S < t + dt - 1e-9:
            reported[kept], tracked[kept] = seen.positions, seen.tracked
            true_wrists[kept] = state.joints[[wrist_index(h) for h in HANDS]]
            times[kept] = t
            kept += 1
    stats["simulated_s"] = step * dt
    features = np.stack([hand_features(reported, h) for h in HANDS], axis=1)
    wrists = reported[:, [wrist_index(h) for h in HANDS]]
    labels = np.stack([area_labels(layout, wrists[:, k]) for k in range(len(HANDS))], axis=1)
    truth = np.stack([area_labels(layout, true_wrists[:, k]) for k in range(len(HANDS))], axis=1)
    valid = np.stack([tracked[:, feature_rows[h]].all(axis=1) for h in HANDS], axis=1)
    ds = IntentDataset(features=features, labels=labels, valid=valid, segment=np.zeros(frames),
                       participant=np.full(frames, participant.seed, dtype=np.uint64), time_s=times,
                       meta=base_meta(layout, "twin"), true_labels=truth)
    return ds, stats


def _session_job(args: tuple) -> tuple[int, IntentDataset, dict[str, Any], float]:
    index, participant, frames, seed, kwargs = args
    t0 = time.perf_counter()
    ds, stats = simulate_session(participant, frames, seed, **kwargs)
    return index, ds, stats, time.perf_counter() - t0


def generate(participants: Sequence[Participant], frames_per_participant: int = DEFAULT_FRAMES_PER_PARTICIPANT,
             seed: int = 0, *, layout: Layout = PICKING_V1, robot: PhantomRobot = PhantomRobot(),
             worker_hz: float = WORKER_HZ, workers: int = 1,
             progress: Callable[[int, int, dict[str, Any]], None] | None = None,
             meta: dict[str, Any] | None = None, camera: CameraConfig | None = None) -> IntentDataset:
    """The dataset of ``participants``, one segment each (segment id = position in ``participants``),
    ``frames_per_participant`` frames each. ``workers`` > 1 simulates participants in that many processes;
    the result is the same whatever ``workers`` is. ``progress(done, total, info)`` is called as each
    participant finishes. ``meta`` entries are added to the dataset's meta (``generator`` is merged).
    ``camera``: where the body tracker is (its noise grows with depth); the twin's default if None."""
    people = list(participants)
    if not people:
        raise ValueError("no participants")
    camera = camera or CameraConfig()
    kwargs = {"layout": layout, "robot": robot, "worker_hz": worker_hz, "camera": camera}
    jobs = [(i, p, frames_per_participant, seed, kwargs) for i, p in enumerate(people)]
    results: dict[int, tuple[IntentDataset, dict[str, Any], float]] = {}

    def done(index: int, ds: IntentDataset, stats: dict[str, Any], seconds: float) -> None:
        results[index] = (ds, stats, seconds)
        if progress is not None:
            progress(len(results), len(people), {"index": index, "seed": people[index].seed, "frames": len(ds),
                                                 "seconds": seconds, **stats})

    workers = max(1, min(int(workers), len(people)))
    if workers == 1:
        for job in jobs:
            done(*_session_job(job))
    else:
        # fork, not spawn: a caller's script needs no ``if __name__ == "__main__"`` guard, and the
        # children run only numpy code of their own.
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork")) as pool:
            for fut in as_completed([pool.submit(_session_job, job) for job in jobs]):
                done(*fut.result())
    parts = [results[i][0] for i in range(len(people))]
    per_person = []
    for i, p in enumerate(people):
        _, stats, seconds = results[i]
        per_person.append({"position": i, "seed": p.seed, "preferred_hand": p.preferred_hand,
                           "body_height_m": p.body_height_m, "peak_hand_speed_m_s": p.peak_hand_speed_m_s,
                           "pace_mean_s": p.pace_mean_s, "both_hands_prob": p.both_hands_prob,
                           "wall_s": seconds, **stats})
    out_meta = base_meta(layout, "twin")
    generator = {
        "seed": int(seed), "frames_per_participant": int(frames_per_participant),
        "duration_s_per_participant": frames_per_participant * PERIOD_S,
        "participant_seeds": [p.seed for p in people],
        "worker_hz": worker_hz,
        "sampling": "newest tracker frame at or before each 150 ms tick",
        "apples_per_run": APPLES_PER_RUN, "apple_radius_m": APPLE_RADIUS_M,
        "tracking": {"camera_eye_m": list(camera.eye_m), "camera_target_m": list(camera.target_m),
                     "params": asdict(TrackingNoiseParams())},
        "robot": asdict(robot),
    }
    extra = dict(meta or {})
    generator.update(extra.pop("generator", {}))
    out_meta.update({"generator": generator, "participants": per_person, **extra})
    return concatenate(parts, out_meta)


# --------------------------------------------------------------------------------------------------
# Summary and command line


def summarise(ds: IntentDataset, seconds: float | None = None) -> dict[str, Any]:
    """Frames, per-hand class counts and fractions, valid frames, usable windows, and (given the wall
    time it took) generation speed."""
    n = len(ds)
    counts = ds.label_counts()
    out: dict[str, Any] = {
        "frames": n,
        "participants": int(np.unique(ds.participant).size),
        "segments": int(np.unique(ds.segment).size),
        "label_counts": counts,
        "label_fractions": {h: {a: (c / n if n else 0.0) for a, c in cs.items()} for h, cs in counts.items()},
        "valid_fraction": {h: float(ds.hand(h).valid.mean()) if n else 0.0 for h in HANDS},
        "windows": {h: int(ds.hand(h).window_starts().size) for h in HANDS},
    }
    if ds.true_labels is not None and n:
        out["label_agreement_with_true_wrist"] = {
            h: float((ds.labels[:, k] == ds.true_labels[:, k]).mean()) for k, h in enumerate(HANDS)}
    if seconds is not None:
        simulated = sum(p.get("simulated_s", 0.0) for p in ds.meta.get("participants", []))
        out["seconds"] = seconds
        out["frames_per_s"] = n / seconds if seconds > 0 else None
        out["simulated_s"] = simulated
        out["simulated_s_per_wall_s"] = simulated / seconds if seconds > 0 else None
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hrcell intent dataset``."""
    parser.add_argument("--split", choices=sorted(DEFAULT_PARTICIPANTS), default="train",
                        help="training or evaluation participants (never the same people)")
    parser.add_argument("--participants", type=int, default=None, metavar="N",
                        help="how many (default: 10 for train, 16 for eval; 3 with --quick)")
    parser.add_argument("--frames-per-participant", type=int, default=None, metavar="N",
                        help=f"150 ms frames per participant (default {DEFAULT_FRAMES_PER_PARTICIPANT}; "
                             f"{QUICK['frames_per_participant']} with --quick)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sessions (apples, robot, worker, noise)")
    parser.add_argument("--out", default=None, metavar="PATH",
                        help="the .npz to write (default data/intent/{split}.npz, {split}-quick.npz with --quick)")
    parser.add_argument("--quick", action="store_true", help="a small dataset in seconds (3 x 600 frames)")
    parser.add_argument("--workers", type=int, default=0, metavar="N",
                        help="processes (default: one per CPU, at most one per participant)")
    parser.add_argument("--json", default=None, metavar="PATH", help="write the summary here")
    parser.add_argument("--camera-from", default=DEFAULT_DEPLOY, metavar="DEPLOY_FILE",
                        help="take the body tracker's camera from this deploy file's twin (default: %(default)s), "
                             "so that the tracking noise is the cell's")


DEFAULT_DEPLOY = "deploy/cell.sim.yaml"


def deploy_camera(path: str) -> CameraConfig:
    """The camera of the twin in a deploy file (its config's ``camera`` over the defaults); ValueError
    when the file is invalid or has no twin."""
    from common.config import build_config
    from common.deploy import load_deployment
    from services.twin.config import Config as TwinConfig

    twins = [s for s in load_deployment(path).services if s.module == "services.twin"]
    if not twins:
        raise ValueError("no twin (services.twin) in this deploy file")
    return build_config(TwinConfig, twins[0].config).camera


def run(args: argparse.Namespace) -> int:
    """``hrcell intent dataset``: generate, save, print the class balance, write ``--json``."""
    from bench.report import print_table, write_json

    split = args.split
    n = args.participants if args.participants is not None else (
        QUICK["participants"] if args.quick else DEFAULT_PARTICIPANTS[split])
    frames = args.frames_per_participant if args.frames_per_participant is not None else (
        QUICK["frames_per_participant"] if args.quick else DEFAULT_FRAMES_PER_PARTICIPANT)
    if n < 1 or frames < 1:
        print("--participants and --frames-per-participant must be at least 1", file=sys.stderr)
        return 2
    out = Path(args.out or f"data/intent/{split}{'-quick' if args.quick else ''}.npz")
    workers = args.workers or min(len(os.sched_getaffinity(0)), n)
    people = train_participants(n) if split == "train" else eval_participants(n)

    def progress(i: int, total: int, info: dict[str, Any]) -> None:
        print(f"participant {i}/{total} (#{info['index']}): {info['frames']} frames, "
              f"{info['simulated_s']:.0f} s simulated in {info['seconds']:.1f} s, {info['runs']} runs, "
              f"{info['worker_picks']} + {info['robot_picks']} apples by worker + robot, "
              f"{info['resets']} resets", file=sys.stderr, flush=True)

    print(f"generating {split}: {n} participants x {frames} frames ({frames * PERIOD_S / 60:.1f} min each), "
          f"{workers} processes", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    pop_seed = TRAIN_POPULATION_SEED if split == "train" else EVAL_POPULATION_SEED
    try:
        camera = deploy_camera(args.camera_from)
    except (OSError, ValueError) as exc:
        print(f"--camera-from {args.camera_from}: {exc}", file=sys.stderr)
        return 2
    print(f"camera at {list(camera.eye_m)} looking at {list(camera.target_m)} ({args.camera_from})", file=sys.stderr)
    ds = generate(people, frames, args.seed, workers=workers, progress=progress, camera=camera,
                  meta={"generator": {"split": split, "population_seed": pop_seed,
                                      "participant_indices": list(range(n))},
                        "command": shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]])})
    seconds = time.perf_counter() - t0
    save_dataset(ds, out)
    summary = {"out": str(out), "split": split, "workers": workers, **summarise(ds, seconds)}
    rows = [{"hand": h, **summary["label_counts"][h], "valid": summary["valid_fraction"][h],
             "windows": summary["windows"][h]} for h in HANDS]
    print(f"{out}: {summary['frames']} frames, {summary['simulated_s']:.0f} s simulated in {seconds:.1f} s "
          f"({summary['simulated_s_per_wall_s']:.0f}x real time, {summary['frames_per_s']:.0f} frames/s)")
    print_table(rows, ["hand", *INTENT_AREAS, "valid", "windows"])
    if args.json:
        write_json(args.json, summary)
    return 0
