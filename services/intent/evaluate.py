"""``hrcell intent eval``: the shipped ONNX models and two baselines on held-out participants' windows;
per-horizon and squeezed accuracy, confusion matrices, a JSON file and a markdown report with plots.

Consumes a model folder (``left.onnx``, ``right.onnx``, ``normaliser.json``, ``model.json``) and an
intent dataset (``services/intent/dataset.py``; by default ``data/intent/eval.npz``, generated for the
evaluation participants when missing). Produces the metrics below for three methods on the same windows:

- ``model``: the network through onnxruntime, exactly as the intent service runs it;
- ``current_area``: the hand stays where it is (the current frame's area for all 7 steps);
- ``constant_velocity``: the wrist keeps its velocity, measured over the last ``cv_frames`` frame
  intervals, and is extrapolated 1..7 steps; each point labelled by the layout like the ground truth.

Squeezed accuracy compares the squeezed label of the 7 predicted labels with the squeezed label of the
7 true ones (``services/intent/squeeze.py``). Confusion rows are the truth, columns the prediction.
No torch here: the metrics and plots are also used by training, the inference path is onnxruntime's.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common import verbs
from proto.intent import INTENT_AREAS
from services.intent.squeeze import COLLABORATIVE_INDICES, NON_COLLABORATIVE_INDEX, SQUEEZED_LABELS, squeeze_indices

HANDS = ("left", "right")
DEFAULT_MODEL_DIR = Path(__file__).resolve().parent / "model"
DEFAULT_EVAL_DATA = Path("data/intent/eval.npz")
METHODS = ("model", "current_area", "constant_velocity")
METHOD_TITLES = {"model": "HIP model", "current_area": "current area", "constant_velocity": "constant velocity"}
SQUEEZED_TARGET = 0.90
"""Squeezed accuracy the model should reach on held-out participants."""
BEAT_BASELINES_FROM_STEP = 3
"""From this horizon (t+3) on, the model should beat both baselines."""
WRIST = slice(9, 12)
"""The wrist's xyz within the 12 features of a hand."""


# --------------------------------------------------------------------------------------------------
# metrics


def confusion(true: np.ndarray, pred: np.ndarray, classes: int) -> np.ndarray:
    """(classes, classes) counts: row = true class, column = predicted class."""
    idx = np.asarray(true, dtype=np.int64).ravel() * classes + np.asarray(pred, dtype=np.int64).ravel()
    return np.bincount(idx, minlength=classes * classes).reshape(classes, classes)


def method_metrics(pred: np.ndarray, true: np.ndarray) -> dict[str, Any]:
    """Accuracy of predicted labels ``pred`` (M, F) against ``true`` (M, F), per horizon and squeezed."""
    pred, true = np.asarray(pred), np.asarray(true)
    if pred.shape != true.shape or pred.ndim != 2:
        raise ValueError(f"pred and true must both be (M, F), got {pred.shape} and {true.shape}")
    k = len(INTENT_AREAS)
    if len(pred) == 0:
        return {"per_horizon": [None] * pred.shape[1], "accuracy": None, "squeezed": None,
                "confusion": np.zeros((k, k), int).tolist(), "windows": 0}
    sp, st = squeeze_indices(pred), squeeze_indices(true)
    # Where the errors are: windows by the first future step whose true area is collaborative.
    collab = np.isin(true, COLLABORATIVE_INDICES)
    onset = np.where(collab.any(axis=1), collab.argmax(axis=1) + 1, 0)  # 0: none of the 7
    by_onset = {int(k): {"windows": int((onset == k).sum()), "squeezed": float((sp[onset == k] == st[onset == k]).mean())}
                for k in range(pred.shape[1] + 1) if (onset == k).any()}  # fmt: skip
    recall = {name: (float((sp[st == i] == i).mean()) if (st == i).any() else None)
              for i, name in enumerate(SQUEEZED_LABELS)}
    present = [v for v in recall.values() if v is not None]
    return {
        "per_horizon": (pred == true).mean(axis=0).tolist(),
        "accuracy": float((pred == true).mean()),
        "squeezed": float((sp == st).mean()),
        "squeezed_recall": recall,
        "squeezed_balanced": float(np.mean(present)),
        "confusion": confusion(true, pred, k).tolist(),
        "confusion_per_horizon": [confusion(true[:, i], pred[:, i], k).tolist() for i in range(pred.shape[1])],
        "squeezed_confusion": confusion(st, sp, len(SQUEEZED_LABELS)).tolist(),
        "squeezed_by_onset": by_onset,
        "windows": int(len(pred)),
    }


# --------------------------------------------------------------------------------------------------
# plots: matplotlib when it is installed (it is not a dependency of hrcell), else drawn with OpenCV

_COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]


def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError:
        return None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def line_plot(path: str | Path, series: dict[str, tuple[Sequence[float], Sequence[float]]], *, title: str,
              xlabel: str, ylabel: str, ylim: tuple[float, float] | None = None, use_matplotlib: bool = True) -> Path:
    """A PNG of one line per ``series`` entry (name -> (x, y)) with a legend."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    plt = _pyplot() if use_matplotlib else None
    if plt is not None:
        fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
        for i, (name, (x, y)) in enumerate(series.items()):
            r, g, b = _COLOURS[i % len(_COLOURS)]
            ax.plot(list(x), [np.nan if v is None else v for v in y], marker="o" if len(x) < 20 else None,
                    markersize=4, color=(r / 255, g / 255, b / 255), label=name)
        ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
        if ylim:
            ax.set_ylim(*ylim)
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(path)
        plt.close(fig)
        return path
    return _cv_line_plot(path, series, title=title, xlabel=xlabel, ylabel=ylabel, ylim=ylim)


def _cv_line_plot(path: Path, series: dict[str, tuple[Sequence[float], Sequence[float]]], *, title: str,
                  xlabel: str, ylabel: str, ylim: tuple[float, float] | None) -> Path:
    import cv2

    w, h, left, right, top, bottom = 640, 400, 70, 20, 40, 50
    img = np.full((h, w, 3), 255, np.uint8)
    xs = [float(v) for x, _ in series.values() for v in x]
    ys = [float(v) for _, y in series.values() for v in y if v is not None and np.isfinite(v)]
    x0, x1 = (min(xs), max(xs)) if xs else (0.0, 1.0)
    y0, y1 = ylim if ylim else ((min(ys), max(ys)) if ys else (0.0, 1.0))
    x1, y1 = (x1 if x1 > x0 else x0 + 1), (y1 if y1 > y0 else y0 + 1)

    def px(x: float, y: float) -> tuple[int, int]:
        return (int(left + (x - x0) / (x1 - x0) * (w - left - right)),
                int(h - bottom - (y - y0) / (y1 - y0) * (h - top - bottom)))

    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.rectangle(img, px(x0, y1), px(x1, y0), (0, 0, 0), 1)
    for i in range(5):
        yv = y0 + (y1 - y0) * i / 4
        cv2.putText(img, f"{yv:.3g}", (5, px(x0, yv)[1] + 4), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        xv = x0 + (x1 - x0) * i / 4
        cv2.putText(img, f"{xv:.3g}", (px(xv, y0)[0] - 10, h - bottom + 18), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, title, (left, 25), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, xlabel, (w // 2 - 40, h - 10), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, ylabel, (5, top - 8), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    for i, (name, (x, y)) in enumerate(series.items()):
        r, g, b = _COLOURS[i % len(_COLOURS)]
        pts = [px(float(a), float(v)) for a, v in zip(x, y, strict=True) if v is not None and np.isfinite(v)]
        if len(pts) > 1:
            cv2.polylines(img, [np.array(pts, np.int32)], False, (b, g, r), 2, cv2.LINE_AA)
        cv2.putText(img, name, (w - right - 170, top + 18 + 18 * i), font, 0.45, (b, g, r), 1, cv2.LINE_AA)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")
    return path


def confusion_plot(path: str | Path, matrix: np.ndarray, labels: Sequence[str], *, title: str,
                   use_matplotlib: bool = True) -> Path:
    """A PNG of a confusion matrix (rows true, columns predicted), shaded by row share, counts written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    m = np.asarray(matrix, dtype=np.int64)
    share = m / np.maximum(m.sum(axis=1, keepdims=True), 1)
    plt = _pyplot() if use_matplotlib else None
    if plt is not None:
        fig, ax = plt.subplots(figsize=(4.2, 3.8), dpi=100)
        ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
        for i in range(m.shape[0]):
            for j in range(m.shape[1]):
                ax.text(j, i, f"{m[i, j]}", ha="center", va="center", fontsize=8,
                        color="white" if share[i, j] > 0.5 else "black")
        ax.set_xticks(range(len(labels)), labels=[lb[:6] for lb in labels])
        ax.set_yticks(range(len(labels)), labels=[lb[:6] for lb in labels])
        ax.set(title=title, xlabel="predicted", ylabel="true")
        fig.tight_layout()
        fig.savefig(path)
        plt.close(fig)
        return path
    import cv2

    cell, margin = 70, 80
    n = m.shape[0]
    img = np.full((margin + n * cell + 10, margin + n * cell + 10, 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(img, title, (5, 20), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for i in range(n):
        cv2.putText(img, labels[i][:6], (5, margin + i * cell + cell // 2), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, labels[i][:6], (margin + i * cell + 5, margin - 10), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        for j in range(n):
            shade = int(255 * (1 - 0.8 * share[i, j]))
            p0 = (margin + j * cell, margin + i * cell)
            cv2.rectangle(img, p0, (p0[0] + cell - 2, p0[1] + cell - 2), (255, shade, shade), -1)
            colour = (255, 255, 255) if share[i, j] > 0.5 else (0, 0, 0)
            cv2.putText(img, str(m[i, j]), (p0[0] + 5, p0[1] + cell // 2), font, 0.45, colour, 1, cv2.LINE_AA)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")
    return path


# --------------------------------------------------------------------------------------------------
# the three methods on one hand's windows


@dataclass
class IntentModel:
    """The exported model as the service runs it: an onnxruntime session and a normaliser per hand."""

    folder: Path
    meta: dict[str, Any]
    sessions: dict[str, Any]
    normalisers: dict[str, Any]

    @classmethod
    def load(cls, folder: str | Path, threads: int = 0) -> IntentModel:
        import onnxruntime as ort

        from services.intent.features import Normaliser

        folder = Path(folder)
        meta = json.loads((folder / "model.json").read_text())
        norms = json.loads((folder / "normaliser.json").read_text())
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads or machine_cores()
        opts.inter_op_num_threads = 1
        sessions = {h: ort.InferenceSession(str(folder / f"{h}.onnx"), opts, providers=["CPUExecutionProvider"])
                    for h in meta.get("hands", HANDS)}
        return cls(folder, meta, sessions, {h: Normaliser.from_json(norms[h]) for h in sessions})

    def predict_probs(self, hand: str, x_raw: np.ndarray, batch: int = 4096) -> np.ndarray:
        """(M, past, 12) raw features in metres -> (M, future, 5) probabilities."""
        x = self.normalisers[hand].apply(np.asarray(x_raw, np.float32))
        sess = self.sessions[hand]
        future = int(self.meta["future"])
        if len(x) == 0:
            return np.zeros((0, future, len(INTENT_AREAS)), np.float32)
        return np.concatenate([sess.run(["probs"], {"x": x[i:i + batch]})[0] for i in range(0, len(x), batch)])


def command_line() -> str:
    """This process's command line as it was typed (``hrcell ...``, or ``python -m services.intent.cli ...``)."""
    return verbs.command_line("services.intent.cli")


def _shown(path: Path) -> str:
    """``path`` relative to the working folder when it lies inside it."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def machine_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def constant_velocity_labels(x_raw: np.ndarray, layout: Any, future: int, cv_frames: int) -> np.ndarray:
    """Labels (M, future) of the wrist extrapolated at its mean velocity over the last ``cv_frames``
    frame intervals of each window ``x_raw`` (M, past, 12), 1..future frames ahead."""
    from services.intent.features import area_labels

    wrist = np.asarray(x_raw, float)[:, :, WRIST]
    if not 1 <= cv_frames < wrist.shape[1]:
        raise ValueError(f"cv_frames must be in [1, {wrist.shape[1] - 1}], got {cv_frames}")
    velocity = (wrist[:, -1] - wrist[:, -1 - cv_frames]) / cv_frames  # metres a frame
    steps = np.arange(1, future + 1, dtype=float)
    points = wrist[:, -1][:, None, :] + steps[None, :, None] * velocity[:, None, :]
    return area_labels(layout, points.reshape(-1, 3)).reshape(len(wrist), future).astype(np.int64)


LIKELY_FRAMES = (0.8, 1.0, 1.2, 1.6)
"""The thresholds of the likely-area rule that ``entry_warnings`` scores (``services.task.strategy.likely_areas``)."""


def entry_warnings(probs: np.ndarray, current: np.ndarray, y: np.ndarray, *, step_s: float,
                   likely_frames: Sequence[float] = LIKELY_FRAMES) -> dict[str, Any]:  # fmt: skip
    """How early each rule names a collaborative area before the hand enters it, and how often it names
    one the hand does not enter: what the task's intent strategy gets from the prediction.

    For every window and collaborative area the hand is not in at frame t (``current``, (M,)): an entry
    when the true labels ``y`` (M, F) have the hand there within the F frames, first at frame k, or
    none. ``recall_by_lead`` [k - 1]: the share of the entries first at frame k (``lead_s`` k * step_s
    ahead) that the rule names the area for at frame t; ``false_alarm``: the share of the windows and
    areas with no entry that it names. Rules: ``squeezed`` (HIP's label of the predicted argmaxes) and
    ``likely_F`` (the area's probabilities ``probs`` (M, F, 5) over the horizon add up to F frames or more).
    """
    probs, current, y = np.asarray(probs, float), np.asarray(current), np.asarray(y)
    future = y.shape[1]
    squeezed = squeeze_indices(probs.argmax(axis=-1)) if len(y) else np.zeros(0, np.int64)
    rules = {"squeezed": lambda x: squeezed == COLLABORATIVE_INDICES.index(x)}
    for f in likely_frames:
        rules[f"likely_{f:g}"] = lambda x, f=f: probs[:, :, x].sum(axis=1) >= f
    hits = {r: np.zeros((future, 2)) for r in rules}
    false = {r: np.zeros(2) for r in rules}
    for x in COLLABORATIVE_INDICES:
        there = y == x
        outside = current != x
        first = np.where(there.any(axis=1), there.argmax(axis=1) + 1, 0)
        never = outside & (first == 0)
        for name, rule in rules.items():
            alarm = rule(x)
            for k in range(1, future + 1):
                sel = outside & (first == k)
                hits[name][k - 1] += (alarm[sel].sum(), sel.sum())
            false[name] += (alarm[never].sum(), never.sum())
    out: dict[str, Any] = {"lead_s": [round(k * step_s, 6) for k in range(1, future + 1)],
                           "entries_by_lead": hits["squeezed"][:, 1].astype(int).tolist()}
    for name in rules:
        out[name] = {"recall_by_lead": [float(a / n) if n else None for a, n in hits[name]],
                     "false_alarm": float(false[name][0] / false[name][1]) if false[name][1] else None}
    return out


def evaluate_dataset(ds: Any, model: IntentModel, *, cv_frames: int = 2) -> dict[str, Any]:
    """The metrics of the three methods on every window of ``ds``: per hand, both hands pooled, and the
    squeezed accuracy per participant."""
    from common.layout import layout as layout_by_name

    layout = layout_by_name(ds.meta.get("layout", "picking-v1"))
    past, future = int(model.meta["past"]), int(model.meta["future"])
    preds: dict[str, dict[str, np.ndarray]] = {}
    truths, whos, all_probs, currents = {}, {}, [], []
    for hand in model.sessions:
        w = hand_windows(ds, hand, None, past, future)
        probs = model.predict_probs(hand, w.x)
        all_probs.append(probs)
        currents.append(w.current)
        preds[hand] = {
            "model": probs.argmax(axis=-1).astype(np.int64),
            "current_area": np.repeat(w.current[:, None], future, axis=1),
            "constant_velocity": constant_velocity_labels(w.x, layout, future, cv_frames),
        }
        truths[hand], whos[hand] = w.y, w.who
    hands = list(preds)
    pooled_true = np.concatenate([truths[h] for h in hands])
    pooled_who = np.concatenate([whos[h] for h in hands])
    out: dict[str, Any] = {}
    for method in METHODS:
        out[method] = method_metrics(np.concatenate([preds[h][method] for h in hands]), pooled_true)
    out["per_hand"] = {h: {m: method_metrics(preds[h][m], truths[h]) for m in METHODS} for h in hands}
    people = sorted({int(p) for p in np.unique(pooled_who)})
    per_person = []
    for person in people:
        sel = pooled_who == person
        row: dict[str, Any] = {"participant": person, "windows": int(sel.sum())}
        truth_sq = squeeze_indices(pooled_true[sel])
        for method in METHODS:
            pred = np.concatenate([preds[h][method] for h in hands])[sel]
            row[f"{method}_squeezed"] = float((squeeze_indices(pred) == truth_sq).mean())
        per_person.append(row)
    out["per_participant"] = per_person
    out["participants"] = people
    out["windows"] = int(len(pooled_true))
    counts = np.bincount(squeeze_indices(pooled_true), minlength=len(SQUEEZED_LABELS))
    out["true_squeezed_counts"] = dict(zip(SQUEEZED_LABELS, counts.tolist(), strict=True))
    # What always answering "non-collaborative" would score: the floor the squeezed accuracy stands on.
    out["non_collaborative_share"] = float(counts[NON_COLLABORATIVE_INDEX] / max(counts.sum(), 1))
    out["targets"] = targets(out)
    out["constant_velocity_frames"] = cv_frames
    out["entry_warning"] = entry_warnings(np.concatenate(all_probs), np.concatenate(currents), pooled_true,
                                          step_s=float(model.meta.get("period_s", 0.15)))  # fmt: skip
    return out


def targets(result: dict[str, Any]) -> dict[str, Any]:
    """Whether the model meets its targets: squeezed accuracy >= 90%, and above both baselines at every
    horizon from t+3 on."""
    model = result["model"]["per_horizon"]
    first = BEAT_BASELINES_FROM_STEP - 1
    margins = {b: [m - v for m, v in zip(model, result[b]["per_horizon"], strict=True)]
               for b in ("current_area", "constant_velocity")}
    beats = all(margins[b][i] > 0 for b in margins for i in range(first, len(model)))
    squeezed = result["model"]["squeezed"]
    return {"squeezed_min": SQUEEZED_TARGET, "squeezed": squeezed, "squeezed_met": bool(squeezed >= SQUEEZED_TARGET),
            "beat_baselines_from_step": BEAT_BASELINES_FROM_STEP, "margin_per_horizon": margins,
            "beats_baselines_met": bool(beats)}


# --------------------------------------------------------------------------------------------------
# data: windows by participant, datasets generated on demand


@dataclass
class HandWindows:
    """Windows of one hand: raw features ``x`` (M, past, 12) float32, labels ``y`` (M, future), the
    current frame's label ``current`` (M,) and each window's participant ``who`` (M,)."""

    x: np.ndarray
    y: np.ndarray
    current: np.ndarray
    who: np.ndarray

    def __len__(self) -> int:
        return len(self.y)


def hand_windows(ds: Any, hand: str, participants: Sequence[int] | None, past: int, future: int) -> HandWindows:
    """The windows of ``hand`` in dataset ``ds`` from the given participants (every one when None)."""
    from services.intent.features import window_starts, windows

    h = ds.hand(hand)
    keep = np.ones(len(h.labels), bool) if participants is None else np.isin(
        h.participant, np.asarray(list(participants), dtype=h.participant.dtype))
    # Dropping frames never joins two segments: a window still lies within one segment id.
    segment, valid = h.segment[keep], h.valid[keep]
    x, y, current = windows(h.features[keep], h.labels[keep], segment, past, future, valid=valid)
    starts = window_starts(segment, valid, past, future)
    return HandWindows(x.astype(np.float32), y, current, h.participant[keep][starts])


def ensure_dataset(path: str | Path, split: str, *, quick: bool = False) -> Any:
    """The dataset at ``path``; when it does not exist, generated first (``split`` "train" or "eval"
    participants, the dataset command's defaults, or its quick size) and saved there."""
    from services.intent import dataset as intent_dataset

    path = Path(path)
    if path.exists():
        return intent_dataset.load_dataset(path)
    n = intent_dataset.QUICK["participants"] if quick else intent_dataset.DEFAULT_PARTICIPANTS[split]
    frames = intent_dataset.QUICK["frames_per_participant"] if quick else intent_dataset.DEFAULT_FRAMES_PER_PARTICIPANT
    people = intent_dataset.train_participants(n) if split == "train" else intent_dataset.eval_participants(n)
    print(f"{path} does not exist: generating {n} {split} participants x {frames} frames", file=sys.stderr, flush=True)
    pop_seed = intent_dataset.TRAIN_POPULATION_SEED if split == "train" else intent_dataset.EVAL_POPULATION_SEED
    ds = intent_dataset.generate(people, frames, 0, workers=min(machine_cores(), n),
                                 meta={"generator": {"split": split, "population_seed": pop_seed,
                                                     "participant_indices": list(range(n))}})
    intent_dataset.save_dataset(ds, path)
    return ds


# --------------------------------------------------------------------------------------------------
# report


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f}"


def _training_lines(training: dict[str, Any] | None) -> list[str]:
    if not training or not training.get("config"):
        return []
    cfg, split = training["config"], training.get("split") or {}
    overlap = training.get("participants_seen_in_training", [])
    seen = (f"**{len(overlap)} evaluation participants were seen in training: {overlap}.**" if overlap
            else "None of the evaluation participants was seen in training or validation.")
    windows = ", ".join(f"{h} {n}" for h, n in (training.get("training_windows") or {}).items())
    best = ", ".join(f"{h} {e}" for h, e in (training.get("best_epochs") or {}).items())
    return [f"The model was trained on `{training.get('dataset')}`: {len(split.get('train_participants', []))} "
            f"participants ({windows} training windows), early-stopped on {len(split.get('val_participants', []))} "
            f"others (best epoch {best}); units {cfg['units']}, layers {cfg['layers']}, dropout {cfg['dropout']}, "
            f"learning rate {cfg['learning_rate']}, batch {cfg['batch_size']}. {seen} "
            f"Training command: `{training.get('command')}`.", ""]


def write_report(result: dict[str, Any], path: str | Path) -> Path:
    """A markdown report of ``result`` with its plots (PNGs beside it, named after it)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stem = path.stem
    future = len(result["model"]["per_horizon"])
    steps = list(range(1, future + 1))
    plots = {"horizon": f"{stem}_accuracy_per_horizon.png"}
    line_plot(path.parent / plots["horizon"],
              {METHOD_TITLES[m]: (steps, result[m]["per_horizon"]) for m in METHODS},
              title="Accuracy per horizon (both hands, held-out participants)", xlabel="horizon (frames of 0.15 s)",
              ylabel="accuracy", ylim=(0.0, 1.0))
    for m in METHODS:
        plots[f"{m}_confusion"] = f"{stem}_confusion_{m}.png"
        confusion_plot(path.parent / plots[f"{m}_confusion"], np.array(result[m]["confusion"]), INTENT_AREAS,
                       title=f"{METHOD_TITLES[m]}: t+1..t+{future}")
        plots[f"{m}_squeezed"] = f"{stem}_squeezed_{m}.png"
        confusion_plot(path.parent / plots[f"{m}_squeezed"], np.array(result[m]["squeezed_confusion"]),
                       SQUEEZED_LABELS, title=f"{METHOD_TITLES[m]}: squeezed")
    t = result["targets"]
    lines = [
        "# Intent model evaluation",
        "",
        f"Model `{result.get('model_dir', '')}`, data `{result.get('data', '')}`: "
        f"{len(result['participants'])} held-out participants, {result['windows']} windows "
        f"(both hands; each window 10 past frames, 7 future labels). Command: `{result.get('command', '')}`.",
        "",
        *_training_lines({**(result.get("model_training") or {}),
                          "participants_seen_in_training": result.get("participants_seen_in_training", [])}),
        "## Targets",
        "",
        f"- squeezed accuracy >= {100 * t['squeezed_min']:.0f}%: model {_pct(t['squeezed'])}% -> "
        f"**{'met' if t['squeezed_met'] else 'not met'}**",
        f"- above both baselines at every horizon from t+{t['beat_baselines_from_step']} on: "
        f"**{'met' if t['beats_baselines_met'] else 'not met'}**",
        "",
        "## Accuracy (%), both hands",
        "",
        "| method | " + " | ".join(f"t+{i}" for i in steps) + " | all | squeezed | squeezed, class-balanced |",
        "| --- | " + " | ".join("---:" for _ in steps) + " | ---: | ---: | ---: |",
    ]
    for m in METHODS:
        r = result[m]
        lines.append(f"| {METHOD_TITLES[m]} | " + " | ".join(_pct(v) for v in r["per_horizon"])
                     + f" | {_pct(r['accuracy'])} | {_pct(r['squeezed'])} | {_pct(r['squeezed_balanced'])} |")
    lines += [
        "",
        f"{_pct(result['non_collaborative_share'])}% of the windows' true squeezed label is non-collaborative, "
        "so always answering non-collaborative would score that squeezed accuracy. The class-balanced "
        "column is the mean of the per-class recalls of the squeezed labels:",
        "",
        "| method | " + " | ".join(SQUEEZED_LABELS) + " |",
        "| --- | " + " | ".join("---:" for _ in SQUEEZED_LABELS) + " |",
    ]
    for m in METHODS:
        rec = result[m]["squeezed_recall"]
        lines.append(f"| {METHOD_TITLES[m]} | " + " | ".join(_pct(rec[k]) for k in SQUEEZED_LABELS) + " |")
    lines += ["", "Where the squeezed errors are: windows by the first of the 7 future frames whose true area is "
              "collaborative (none: the hand stays out of A, B, C). A visit that starts at t+3 or later is a reach "
              "that has barely begun, or not begun, at frame t; its squeezed label is collaborative only if the "
              "hand is to stay three frames or more.", "",
              "| first collaborative frame | windows | " + " | ".join(METHOD_TITLES[m] for m in METHODS) + " |",
              "| --- | ---: | " + " | ".join("---:" for _ in METHODS) + " |"]
    onsets = sorted({int(k) for m in METHODS for k in result[m].get("squeezed_by_onset", {})})
    for k in onsets:
        rows = [result[m]["squeezed_by_onset"].get(str(k), result[m]["squeezed_by_onset"].get(k)) for m in METHODS]
        windows = next(r["windows"] for r in rows if r)
        lines.append(f"| {'none' if k == 0 else f't+{k}'} | {windows} | "
                     + " | ".join(_pct(r["squeezed"]) if r else "" for r in rows) + " |")
    warn = result.get("entry_warning")
    if warn:
        rules = [k for k in warn if k not in ("lead_s", "entries_by_lead")]
        lines += ["", "How early the model names an area before the hand enters it (both hands): of the entries "
                  "into a collaborative area first seen that far ahead, the share the rule names at frame t; and "
                  "of the windows and areas with no entry within the horizon, the share it names (false alarm). "
                  "*likely F*: the area's predicted probabilities over the 7 frames add up to F frames or more "
                  "(the task's `intent_likely_frames`).", "",
                  "| rule | " + " | ".join(f"{t:.2f} s" for t in warn["lead_s"]) + " | false alarm |",
                  "| --- | " + " | ".join("---:" for _ in warn["lead_s"]) + " | ---: |",
                  "| (entries) | " + " | ".join(str(n) for n in warn["entries_by_lead"]) + " | |"]
        for r in rules:
            lines.append(f"| {r.replace('_', ' ')} | " + " | ".join(_pct(v) for v in warn[r]["recall_by_lead"])
                         + f" | {_pct(warn[r]['false_alarm'])} |")
    lines += ["", f"![accuracy per horizon]({plots['horizon']})", "", "## Per hand (%)", "",
              "| hand | method | t+1 | t+4 | t+7 | all | squeezed |",
              "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    for h, by_method in result["per_hand"].items():
        for m in METHODS:
            r = by_method[m]
            ph = r["per_horizon"]
            lines.append(f"| {h} | {METHOD_TITLES[m]} | {_pct(ph[0])} | {_pct(ph[min(3, future - 1)])} | "
                         f"{_pct(ph[-1])} | {_pct(r['accuracy'])} | {_pct(r['squeezed'])} |")
    lines += ["", "## Squeezed accuracy per participant (%)", "",
              "| participant | windows | " + " | ".join(METHOD_TITLES[m] for m in METHODS) + " |",
              "| --- | ---: | " + " | ".join("---:" for _ in METHODS) + " |"]
    for row in result["per_participant"]:
        lines.append(f"| {row['participant']} | {row['windows']} | "
                     + " | ".join(_pct(row[f"{m}_squeezed"]) for m in METHODS) + " |")
    counts = ", ".join(f"{k}: {v}" for k, v in result["true_squeezed_counts"].items())
    lines += ["", f"True squeezed labels of the windows: {counts}.", "", "## Confusion matrices",
              "", "Rows are the true class, columns the predicted one; shading is the share of the row.", ""]
    for m in METHODS:
        lines.append(f"![{m} confusion]({plots[f'{m}_confusion']}) ![{m} squeezed]({plots[f'{m}_squeezed']})")
        lines.append("")
    lines += [
        "## Methods",
        "",
        "- *HIP model*: the exported ONNX networks run by onnxruntime on normalised windows, as the intent "
        "service does.",
        "- *current area*: the area of the wrist at frame t, for every future step.",
        f"- *constant velocity*: the wrist's mean velocity over its last {result['constant_velocity_frames']} "
        "frame intervals, extrapolated 1..7 frames and labelled by the layout.",
        "- *squeezed*: HIP's rule (`services/intent/squeeze.py`) on the 7 predicted labels, against the same "
        "rule on the 7 true labels.",
        "",
    ]
    path.write_text("\n".join(lines))
    return path


# --------------------------------------------------------------------------------------------------
# the command


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL_DIR, help="model folder (default: the shipped one)")
    p.add_argument("--data", type=Path, default=None,
                   help=f"evaluation dataset .npz (default {DEFAULT_EVAL_DATA}, generated when missing; "
                        "with --quick a small one in data/intent/eval-quick.npz)")
    p.add_argument("--cv-frames", type=int, default=2,
                   help="frame intervals the constant-velocity baseline averages its velocity over")
    p.add_argument("--quick", action="store_true", help="a small generated evaluation set (3 participants)")
    p.add_argument("--json", default=None, metavar="PATH", help="write every number here")
    p.add_argument("--report", default=None, metavar="PATH", help="write a markdown report (plots beside it)")


def run(args: argparse.Namespace) -> int:
    from bench.report import print_table, write_json

    t0 = time.monotonic()
    data = args.data or (Path("data/intent/eval-quick.npz") if args.quick else DEFAULT_EVAL_DATA)
    ds = ensure_dataset(data, "eval", quick=args.quick)
    model = IntentModel.load(args.model)
    result = evaluate_dataset(ds, model, cv_frames=args.cv_frames)
    meta = model.meta
    seen = {int(p) for part in (meta.get("split") or {}).values() for p in part}
    result["participants_seen_in_training"] = sorted(seen & set(result["participants"]))
    result.update({"model_dir": _shown(args.model), "data": _shown(data), "data_meta": ds.meta,
                   "command": command_line(), "seconds": round(time.monotonic() - t0, 1),
                   "model_training": {"command": meta.get("command"), "config": meta.get("config"),
                                      "split": meta.get("split"), "dataset": meta.get("dataset", {}).get("path"),
                                      "best_epochs": {h: m.get("best_epoch")
                                                      for h, m in meta.get("metrics", {}).items()},
                                      "training_windows": {h: m.get("training_windows")
                                                           for h, m in meta.get("metrics", {}).items()}}})
    rows = [{"method": METHOD_TITLES[m], **{f"t+{i + 1}": 100 * v for i, v in enumerate(result[m]["per_horizon"])},
             "squeezed": 100 * result[m]["squeezed"]} for m in METHODS]
    print(f"{result['windows']} windows of {len(result['participants'])} participants; accuracy (%):")
    print_table(rows, ["method", *(f"t+{i + 1}" for i in range(len(result["model"]["per_horizon"]))), "squeezed"])
    tg = result["targets"]
    print(f"targets: squeezed >= {100 * tg['squeezed_min']:.0f}%: {'met' if tg['squeezed_met'] else 'NOT met'}; "
          f"above both baselines from t+{tg['beat_baselines_from_step']}: "
          f"{'met' if tg['beats_baselines_met'] else 'NOT met'}")
    if args.json:
        write_json(args.json, result)
    if args.report:
        write_report(result, args.report)
        print(f"report: {args.report}")
    return 0


__all__ = [
    "HandWindows", "IntentModel", "command_line", "confusion", "confusion_plot", "constant_velocity_labels",
    "ensure_dataset", "evaluate_dataset", "hand_windows", "line_plot", "machine_cores", "method_metrics", "run",
    "targets", "write_report",
]
