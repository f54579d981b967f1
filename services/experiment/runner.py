"""One participant's session in the cell: the deploy file's services on the bus, in lockstep, until its runs
are done.

Consumes the experiment's settings, a strategy and a participant; produces the session's ``RunResult``s
(``services.experiment.kpi``). The cell is the deploy file's (``deploy/cell.sim.yaml`` by default: the
same services as ``hrcell up``) without its recorder, brought up by a ``Supervisor`` on a loopback port of
its own, with these changes: the twin runs in lockstep without rendering (unless the detector needs the
camera), waiting for intent, safety, arm and task at every step; the participant, the scene seed, the
task's strategy and the perception's detector are the session's. This process joins the bus as a probe
and reads the KPIs from the messages the cell publishes: nothing is taken from inside the services.

A session ends after ``runs`` runs, after a run that reached ``max_run_s`` of simulated time (worker
and robot can wait on each other for good: the robot holds while a hand it cannot see is near, the
worker waits for the robot to clear its apple), or when the cell fails: it stops advancing for
``stall_s`` of wall time, or the supervisor gives up on a service. A session cut off that way is
continued by a new one, its first run numbered next and its scene seeded anew (``session_seed``), until
the participant has ``runs`` runs. A failed session raises ``SessionError`` with the reason and its run
folder; a cell whose loopback port was taken before its bus bound it is brought up again on another.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from common.bus import Bus, BusOptions, free_loopback_endpoint
from common.deploy import Deployment, load_deployment
from common.stepclock import StepClock
from common.supervisor import Supervisor
from proto import Flag, Skeleton, topics
from services.experiment.kpi import ALONE, RunResult, Session
from services.intent.config import SHIPPED_MODEL_DIR
from services.perception.config import DETECTORS, NEEDS
from services.task.config import Config as TaskConfig
from services.task.strategy import likely_areas

log = logging.getLogger("hrcell.experiment")
PORT_TRIES = 3
"""How many loopback ports a session's cell is brought up on before its session fails (``run_session``)."""
ADDRESS_IN_USE = "Address already in use"
"""What a Zenoh session that could not bind its listener says (the OS's error, errno 98)."""

STRATEGIES = ("detection", "tracking", "intent")
KNOWN = (*STRATEGIES, ALONE)
SAFETY = ("monitor", "contact")
"""``monitor``: the cell's safety service as ``hrcell up`` runs it (separation monitoring and the virtual
force slow and stop the arms near the worker). ``contact``: neither acts (``safety.separation.enabled``,
``safety.force.enabled`` off), as on HIP's YuMi, which had nothing but its protective stop at a contact;
the fail-safe stops on stale inputs stay, and a contact still costs the arm its protective stop."""
LOCKSTEP_SERVICES = ("intent", "safety", "arm", "task")
LEFT_OUT = ("recorder",)
EVENTS = "events.jsonl"
"""In a session's run folder: its timeline as the probe saw it on the bus, one JSON object a line, each with
``t_s`` (simulated) and ``kind``: ``collision`` (the arm, the links, where, the worker's wrists and hand
tips then: ``wrists_m``, ``tips_m``), ``task`` (an arm's phase, flag or target area changed), ``intent``
(a hand's squeezed label or its likely areas at the task's default threshold changed: ``squeezed``,
``likely``), ``reset`` (the twin's start signal, ``reason`` "start", and each press of the button).
``hrcell experiment collisions`` reads them (``services.experiment.timeline``)."""
WRISTS = ("wrist_left", "wrist_right")
TIPS = ("hand_tip_left", "hand_tip_right")
LIKELY_FRAMES = TaskConfig.intent_likely_frames


@dataclass(frozen=True)
class Settings:
    """What an experiment runs; the fields that shape its results (all but ``stall_s``) must match for
    an interrupted experiment to resume."""

    deploy: str = "deploy/cell.sim.yaml"
    strategies: tuple[str, ...] = STRATEGIES
    participants: tuple[int, ...] = tuple(range(16))
    """The twin's participant numbers (``twin.participant_seed``): 0-15 are the intent model's evaluation
    participants, never trained on (``services.intent.dataset.eval_participants``)."""
    runs: int = 4
    max_run_s: float = 300.0
    """A run still going after this much simulated time is cut off (unfinished), s."""
    perception: str = "oracle"
    safety: str = "monitor"
    """One of ``SAFETY``."""
    seed: int = 0
    """The scene seed of participant p's session is ``seed * 1000 + p``: the same for every strategy."""
    lockstep_period_s: float = 0.05
    stall_s: float = 60.0
    """A cell that does not advance for this long (wall clock, s) has failed."""

    def __post_init__(self) -> None:
        bad = [s for s in self.strategies if s not in KNOWN]
        if bad or not self.strategies or len(set(self.strategies)) < len(self.strategies):
            raise ValueError(f"strategies must be among {', '.join(KNOWN)}, each once, not {list(self.strategies)}")
        if not self.participants or any(p < 0 for p in self.participants):
            raise ValueError(f"participants must be numbers 0 or more, not {list(self.participants)}")
        if self.runs < 1:
            raise ValueError(f"runs must be 1 or more, not {self.runs}")
        if self.max_run_s <= 0:
            raise ValueError(f"max_run_s must be above 0, not {self.max_run_s}")
        if self.safety not in SAFETY:
            raise ValueError(f"safety must be {' or '.join(SAFETY)}, not {self.safety!r}")
        if self.perception not in DETECTORS:
            raise ValueError(f"perception must be {', '.join(DETECTORS[:-1])} or {DETECTORS[-1]}, not {self.perception!r}")

    def identity(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("stall_s")
        d["strategies"], d["participants"] = list(self.strategies), list(self.participants)
        return d

    def session_seed(self, participant: int, first_run: int = 1) -> int:
        return self.seed * 1000 + participant + 100_000 * (first_run - 1)

    def overrides(self, strategy: str, participant: int, first_run: int = 1) -> list[str]:
        waits = ", ".join(LOCKSTEP_SERVICES)
        # The services act once a step, on the newest arm states (safety judges each step at its tick). One
        # state an arm a step, at the step's end, is the one they read at the robot's own rate too (Baxter's
        # 100 Hz: the last of five); the other four cost the cell about a sixth of its CPU (each went to four
        # services).
        state_hz = 1.0 / self.lockstep_period_s
        return [
            "twin.mode=lockstep", f"twin.lockstep_services=[{waits}]", f"twin.lockstep_period_s={self.lockstep_period_s}",
            f"twin.joint_state_hz={state_hz}", f"twin.gripper_state_hz={state_hz}",
            f"twin.render={'true' if 'rgb' in NEEDS[self.perception] else 'false'}",
            f"twin.participant_seed={participant}", f"twin.seed={self.session_seed(participant, first_run)}",
            # The worker alone: a task service with no arm (its strategy moot), the robot at home.
            *(["task.strategy=detection", "task.arms=[]"] if strategy == ALONE else [f"task.strategy={strategy}"]),
            f"perception.detector={self.perception}",
        ] + (["safety.separation.enabled=false", "safety.force.enabled=false"] if self.safety == "contact" else [])  # fmt: skip


MODEL_FILES = ("left.onnx", "right.onnx", "normaliser.json")
"""What of an intent model folder decides its predictions (``model.json`` only describes how it was made)."""
REPO_ROOT = Path(__file__).resolve().parents[2]


def code_commit(root: Path = REPO_ROOT) -> str:
    """The git commit of the code at ``root``, ``+dirty`` after it when tracked files differ from it; empty
    outside a git checkout (or without git)."""
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return ""
        changed = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                 capture_output=True, text=True, timeout=10)  # fmt: skip
    except (OSError, subprocess.TimeoutExpired):
        return ""
    return head.stdout.strip() + ("+dirty" if changed.returncode != 0 or changed.stdout.strip() else "")


def model_digest(model_dir: str | Path) -> str:
    """The first 12 hex digits of the sha256 of an intent model's ``MODEL_FILES``, in that order (each
    file's name and length before its bytes); empty when one is missing."""
    h = hashlib.sha256()
    for name in MODEL_FILES:
        path = Path(model_dir) / name
        if not path.is_file():
            return ""
        data = path.read_bytes()
        h.update(f"{name}\0{len(data)}\0".encode())
        h.update(data)
    return h.hexdigest()[:12]


def provenance(settings: Settings) -> dict[str, str]:
    """What the runs run with beyond their settings, for each ``RunResult``: the code's commit and the intent
    model of the deploy file's intent service (``code_commit``, ``model_digest``)."""
    d = load_deployment(settings.deploy)
    intent = next((s for s in d.services if s.name == "intent"), None)
    model = "" if intent is None else model_digest(intent.config.get("model_dir", SHIPPED_MODEL_DIR))
    return {"commit": code_commit(), "intent_model": model}


class SessionError(RuntimeError):
    """A session whose cell failed; ``run_dir`` holds its logs."""

    def __init__(self, reason: str, run_dir: Path):
        super().__init__(f"{reason} (logs in {run_dir})")
        self.run_dir = run_dir


def deployment_for(settings: Settings, strategy: str, participant: int, first_run: int = 1) -> Deployment:
    """The deploy file with the session's overrides, without the services left out."""
    d = load_deployment(settings.deploy, settings.overrides(strategy, participant, first_run))
    missing = [s for s in ("twin", *LOCKSTEP_SERVICES, "planner", "perception") if s not in {x.name for x in d.services}]
    if missing:
        raise ValueError(f"{settings.deploy}: the experiment needs the services {', '.join(missing)}")
    return dataclasses.replace(d, services=tuple(s for s in d.services if s.name not in LEFT_OUT))


@dataclass
class _Probe:
    session: Session
    clock: StepClock = field(default_factory=StepClock)
    lock: threading.Lock = field(default_factory=threading.Lock)
    advanced_at: float = field(default_factory=time.monotonic)
    last_step: int = -1
    events: IO[str] | None = None
    """Where the session's timeline goes (``EVENTS``), one JSON object a line; None: nowhere."""
    _last: dict[str, tuple] = field(default_factory=dict)
    _skeleton: Skeleton | None = None
    """The newest skeleton (its wrists go in a collision's line)."""
    cut: RunResult | None = None
    """The run cut off at ``max_run_s``, on the first tick past it (not when the session's loop next looks)."""

    def _log(self, kind: str, t_s: float, **fields) -> None:
        if self.events is not None:
            self.events.write(json.dumps({"t_s": round(t_s, 3), "kind": kind, **fields}) + "\n")

    def _changed(self, key: str, value: tuple) -> bool:
        if self._last.get(key) == value:
            return False
        self._last[key] = value
        return True

    def on_clock(self, key: str, tick) -> None:
        self.clock.on_clock(key, tick)
        if tick.mode == "lockstep" and tick.step != self.last_step:
            with self.lock:
                self.last_step = tick.step
                self.advanced_at = time.monotonic()
                self.session.start(self.clock.now_s, time.monotonic())
                if self.cut is None:
                    self.cut = self.session.cut_off(self.clock.now_s, time.monotonic())

    def on_collision(self, key: str, msg) -> None:
        with self.lock:
            t = self.clock.time_of(msg.header)
            self.session.on_collision(t, msg.human_link, msg.arm)
            self._log("collision", t, arm=msg.arm, human_link=msg.human_link, robot_link=msg.robot_link,
                      position_m=[round(v, 3) for v in msg.position_m], wrists_m=self._joints(WRISTS),
                      tips_m=self._joints(TIPS))  # fmt: skip

    def _joints(self, names: tuple[str, ...]) -> dict[str, list[float]]:
        joints = self._skeleton.joints if self._skeleton is not None else []
        return {j.name: [round(v, 3) for v in j.xyz_m] for j in joints if j.name in names}

    def on_task(self, key: str, msg) -> None:
        with self.lock:
            t = self.clock.time_of(msg.header)
            for arm in msg.arms:
                self.session.on_task_flag(arm.arm, str(arm.flag), t, arm.phase)
                if self._changed(f"task:{arm.arm}", (arm.phase, str(arm.flag), arm.target_area)):
                    self._log("task", t, arm=arm.arm, phase=arm.phase, flag=str(arm.flag), target_area=arm.target_area)

    def on_intent(self, key: str, msg) -> None:
        with self.lock:
            likely = sorted(likely_areas(msg.probabilities, msg.areas, LIKELY_FRAMES))
            if self._changed(f"intent:{msg.hand}", (msg.squeezed, *likely)):
                self._log("intent", self.clock.time_of(msg.header), hand=msg.hand, squeezed=msg.squeezed, likely=likely)

    def on_skeleton(self, key: str, msg) -> None:
        with self.lock:
            self._skeleton = msg  # kept as it is: read only at a collision

    def on_safety(self, key: str, msg) -> None:
        with self.lock:
            t = self.clock.time_of(msg.header)
            for arm in msg.arms:
                self.session.on_flag(arm.arm, "STOP" if arm.flag == Flag.STOP else str(arm.flag), t)
                if arm.closest_human_link:  # (none: no worker to measure, the arm stopped for that)
                    self.session.on_distance(arm.arm, arm.min_distance_m, t)

    def on_reset(self, key: str, msg) -> None:
        with self.lock:
            t = self.clock.time_of(msg.header)
            self._log("reset", t, reason=msg.reason, finished=msg.finished, robot_apples=msg.robot_apples)
            if msg.reason == "start":
                self.session.start(self.clock.now_s, time.monotonic())
                self.session.on_start_signal(t, time.monotonic())
                return
            self.session.on_reset(t, time.monotonic(), finished=msg.finished, robot_apples=msg.robot_apples)


class _PortTaken(SessionError):
    """The loopback port picked for the session's cell was taken before its bus bound it."""


def run_session(settings: Settings, strategy: str, participant: int, run_dir: Path,
                on_run: Callable[[RunResult], None] | None = None, stop: threading.Event | None = None,
                first_run: int = 1) -> list[RunResult]:  # fmt: skip
    """Bring the cell up for one participant and strategy, and return its runs' results (runs
    ``first_run`` to ``settings.runs``, or fewer when one is cut off). A cell whose port was taken
    between its pick and its bind (by another session's ephemeral port: the OS picks both) comes up
    again on another, up to ``PORT_TRIES`` times."""
    for _ in range(PORT_TRIES - 1):
        try:
            return _session(settings, strategy, participant, run_dir, on_run, stop, first_run)
        except _PortTaken as exc:
            log.warning("%s: bringing the cell up again on another port", exc)
    return _session(settings, strategy, participant, run_dir, on_run, stop, first_run)


def _session(settings: Settings, strategy: str, participant: int, run_dir: Path,
             on_run: Callable[[RunResult], None] | None, stop: threading.Event | None,
             first_run: int) -> list[RunResult]:  # fmt: skip
    d = deployment_for(settings, strategy, participant, first_run)
    endpoint = free_loopback_endpoint()
    section = d.bus_for("local")
    sup = Supervisor(d, run_dir=run_dir, bus_options=dataclasses.replace(section.supervisor_options(), listen=[endpoint]))
    session = Session(strategy, participant, settings.max_run_s, perception=settings.perception,
                      seed=settings.session_seed(participant, first_run), first_run=first_run)  # fmt: skip
    wanted = settings.runs - first_run + 1
    Path(sup.run_dir).mkdir(parents=True, exist_ok=True)
    events = open(Path(sup.run_dir) / EVENTS, "w")
    probe = _Probe(session, events=events)
    halt = threading.Event()
    codes: list[int] = []
    raised: list[Exception] = []

    def cell() -> None:
        try:
            codes.append(sup.run(stop=halt))
        except Exception as exc:  # (the supervisor could not start: its bus, its run folder)
            raised.append(exc)

    thread = threading.Thread(target=cell, name="experiment-cell", daemon=True)
    thread.start()
    reported = 0
    try:
        with Bus(BusOptions(connect=[endpoint], listen=["tcp/127.0.0.1:0"]), cell=d.cell, service="experiment") as bus:
            subs = [
                bus.subscribe_stream(topics.CLOCK, "twin", callback=probe.on_clock),
                bus.subscribe_stream(topics.COLLISION, "twin", callback=probe.on_collision),
                bus.subscribe_stream(topics.RESET, "twin", callback=probe.on_reset),
                bus.subscribe_stream(topics.SAFETY, "safety", callback=probe.on_safety),
                bus.subscribe_stream(topics.TASK_STATUS, "task", callback=probe.on_task),
                bus.subscribe_stream(topics.INTENT, "intent", callback=probe.on_intent),
                bus.subscribe_stream(topics.SKELETON, "twin", callback=probe.on_skeleton),
            ]
            probe.advanced_at = time.monotonic() + 120.0  # bringing the cell up takes a while; then stall_s applies
            while True:
                if stop is not None and stop.is_set():
                    break
                time.sleep(0.2)
                with probe.lock:
                    cut = probe.cut
                    results = list(session.results)
                    stalled = time.monotonic() - probe.advanced_at
                for r in results[reported:]:
                    reported += 1
                    if on_run is not None:
                        on_run(r)
                if cut is not None or len(results) >= wanted:
                    break
                if not thread.is_alive():
                    if raised and ADDRESS_IN_USE in str(raised[0]) and not results:
                        raise _PortTaken(f"the port of the cell's bus, {endpoint}, was taken", sup.run_dir)
                    why = (f"supervisor exit code {codes[0]}" if codes
                           else f"the supervisor failed: {raised[0]}" if raised else "the supervisor ended")
                    raise SessionError(f"the cell stopped ({why})", sup.run_dir)
                if stalled > settings.stall_s:
                    raise SessionError(f"the lockstep clock has not advanced for {stalled:.0f} s (step {probe.last_step})", sup.run_dir)
            for sub in subs:
                sub.close()
    finally:
        halt.set()
        thread.join(60)
        with probe.lock:
            probe.events = None
        events.close()
    if sup.failed and len(session.results) < wanted and not (session.results and not session.results[-1].finished):
        if stop is None or not stop.is_set():
            raise SessionError("a service failed", sup.run_dir)
    return session.results[:wanted]
