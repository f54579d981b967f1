"""``hrcell perception eval``: the classical and the learned detector on held-out twin scenes; per detector
and per class its precision, recall and 3D centroid error, and its time a frame (for the learned one
also its network's alone, through onnxruntime), printed and (``--json``) written.

The scenes: ``--scenes`` (default 300; 40 with ``--quick``) of the ``heldout`` split
(``scenes.SPLITS``: other seeds than training and validation, and lighting, clutter, camera jitter and
depth noise partly outside their ranges), rendered here (the same scenes every time) unless ``--data``
names a file ``hrcell perception dataset`` wrote.

The rule (``match_scene``): the true objects to find are those with at least their class's
``VISIBLE_MIN_PX`` pixels in view (the renderer's segmentation; a sole or a box seen by fewer, less than
about half of it, cannot be placed by the part in view); a detection matches a true object of its class when its 3D
centroid lies within ``MATCH_DISTANCE_M`` of the object's true centre, closest pairs first, each object
and detection matched at most once. A detection matched to an object that is in view by fewer pixels is
not counted either way (finding it is no error, missing it neither). Precision: matched / counted
detections; recall: matched / objects to find; the centroid error: the distances of the matched pairs
(mean, median, 90th percentile, m). Both detectors' detections are those the service would publish
(confidence at least the service's ``min_confidence``).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from proto import DetectedObject

MATCH_DISTANCE_M = 0.02
VISIBLE_MIN_PX = {"apple": 5, "shoe_sole": 80, "box": 60}
"""Per class, an object with fewer pixels in view is not one a detector must find: a full apple has
9-13 at the cell's camera, a sole 160-190, a box 120-320 (the smallest, 12 x 12 x 8 cm, about 120)."""
DEFAULT_VISIBLE_MIN_PX = 5
"""For a class ``VISIBLE_MIN_PX`` does not name."""


def visible_min_px(class_name: str) -> int:
    return VISIBLE_MIN_PX.get(class_name, DEFAULT_VISIBLE_MIN_PX)
DEFAULT_SCENES, QUICK_SCENES = 300, 40
DETECTORS = ("classical", "learned")


@dataclass
class Tally:
    """Matches over a set of frames."""

    matched: int = 0
    false: int = 0
    missed: int = 0
    ignored: int = 0
    errors_m: list[float] = field(default_factory=list)

    def add(self, other: Tally) -> None:
        self.matched += other.matched
        self.false += other.false
        self.missed += other.missed
        self.ignored += other.ignored
        self.errors_m += other.errors_m

    def summary(self) -> dict[str, Any]:
        """precision, recall, f1, centroid_error_m {mean, median, p90, n}, and the counts; None where a
        rate has nothing to count."""
        detections, objects = self.matched + self.false, self.matched + self.missed
        precision = self.matched / detections if detections else None
        recall = self.matched / objects if objects else None
        f1 = 2 * precision * recall / (precision + recall) if precision and recall else 0.0
        e = np.asarray(self.errors_m, float)
        error = {"mean": float(e.mean()), "median": float(np.median(e)), "p90": float(np.percentile(e, 90))} if e.size else \
            {"mean": None, "median": None, "p90": None}  # fmt: skip
        return {"precision": precision, "recall": recall, "f1": f1, "centroid_error_m": {**error, "n": int(e.size)},
                "matched": self.matched, "false_detections": self.false, "missed": self.missed, "ignored": self.ignored}  # fmt: skip


def match_scene(found: Sequence[DetectedObject], class_names: Sequence[str], centres_m: np.ndarray, classes: np.ndarray,
                pixels: np.ndarray, *, max_distance_m: float = MATCH_DISTANCE_M, min_pixels: int | None = None) -> Tally:
    """One frame's tally (see the module's doc): ``found`` against its true objects' centres (M, 3) m,
    class indices into ``class_names`` (M,) and pixels in view (M,); ``min_pixels``: the pixels an
    object to find needs, every class's (default: its class's ``VISIBLE_MIN_PX``)."""
    seen = np.nonzero(pixels > 0)[0]
    need = np.array([min_pixels if min_pixels is not None else visible_min_px(class_names[int(k)]) for k in classes], int)
    pairs = []
    for d, obj in enumerate(found):
        c = np.asarray(obj.centroid_m, float)
        for t in seen:
            dist = float(np.linalg.norm(c - centres_m[t]))
            if dist <= max_distance_m and class_names[int(classes[t])] == obj.class_name:
                pairs.append((dist, d, int(t)))
    pairs.sort()
    used_d: set[int] = set()
    used_t: set[int] = set()
    tally = Tally()
    for dist, d, t in pairs:
        if d in used_d or t in used_t:
            continue
        used_d.add(d)
        used_t.add(t)
        if pixels[t] >= need[t]:
            tally.matched += 1
            tally.errors_m.append(dist)
        else:
            tally.ignored += 1
    tally.false = len(found) - len(used_d)
    tally.missed = int(sum(1 for t in seen if pixels[t] >= need[t] and int(t) not in used_t))
    return tally


def evaluate(detect: Callable[[int], list[DetectedObject]], scenes: Any, min_confidence: float) -> dict[str, Any]:
    """A detector (``detect(i)``: scene ``i``'s objects) over ``scenes`` (a ``scenes.SceneSet``): the
    tally's summary over every class, each class's (``classes``) and the detection time per frame (ms).
    A detection of a class the scenes do not hold counts as false in the summary over every class."""
    names = [c.name for c in scenes.classes]
    total, times = Tally(), []
    per_class = {name: Tally() for name in names}
    for i in range(len(scenes)):
        t0 = time.perf_counter()
        found = [o for o in detect(i) if o.confidence >= min_confidence]
        times.append(time.perf_counter() - t0)
        idx = scenes.objects_of(i)
        centres, classes, pixels = scenes.object_centre_m[idx], scenes.object_class[idx], scenes.object_pixels[idx]
        total.add(match_scene(found, names, centres, classes, pixels))
        for k, name in enumerate(names):
            mine = classes == k
            per_class[name].add(match_scene([o for o in found if o.class_name == name], names, centres[mine],
                                            classes[mine], pixels[mine]))  # fmt: skip
    ms = np.asarray(times) * 1e3
    return {**total.summary(), "classes": {name: t.summary() for name, t in per_class.items()},
            "detect_ms": {"median": float(np.median(ms)), "p90": float(np.percentile(ms, 90))}}


def network_timing(detector: Any, scenes: Any, frames: int = 50) -> dict[str, Any]:
    """How long the learned detector's network alone takes a frame through onnxruntime (its
    ``threads``), ms, over up to ``frames`` of ``scenes`` after one untimed run."""
    from services.perception.learned import height_above_bench, network_input

    table = detector.layout.table_height_m
    inputs = []
    for i in range(min(frames, len(scenes))):
        height, _, valid = height_above_bench(scenes.depth_mm[i], scenes.info(i), table)
        inputs.append(network_input(scenes.rgb[i], height, valid, detector.meta.normalisation))
    detector.run_network(inputs[0])
    times = []
    for x in inputs:
        t0 = time.perf_counter()
        detector.run_network(x)
        times.append((time.perf_counter() - t0) * 1e3)
    return {"median": float(np.median(times)), "p90": float(np.percentile(times, 90)), "threads": detector.config.threads,
            "frame_px": list(scenes.depth_mm.shape[2:0:-1])}  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hrcell perception eval``."""
    from services.perception.scenes import DEFAULT_DEPLOY, SPLITS

    parser.add_argument("--json", default=None, metavar="PATH", help="write the report here")
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_SCENES} scenes (about a minute)")
    parser.add_argument("--scenes", type=int, default=None, metavar="N", help=f"scenes to render (default {DEFAULT_SCENES})")
    parser.add_argument("--split", choices=sorted(SPLITS), default="heldout",
                        help="the scenes' split (default %(default)s; val: the training ranges, for comparison)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the scenes (with the split's own)")
    parser.add_argument("--data", default=None, metavar="PATH", help="scenes from this file instead of rendering them")
    parser.add_argument("--model", default="", metavar="DIR", help="the learned detector's model folder (default: the shipped one)")
    parser.add_argument("--detectors", default=",".join(DETECTORS), help="comma-separated (default: %(default)s)")
    parser.add_argument("--camera-from", default=DEFAULT_DEPLOY, metavar="DEPLOY_FILE",
                        help="the camera of this deploy file's twin (default: %(default)s)")


def run(args: argparse.Namespace) -> int:
    """``hrcell perception eval``: load or render the scenes, run each detector, print and write the report."""
    from bench.report import print_table, write_json
    from common.layout import layout as layout_by_name
    from common.verbs import command_line
    from services.perception.classical import ClassicalDetector
    from services.perception.config import Config
    from services.perception.learned import LearnedConfig, LearnedDetector
    from services.perception.scenes import camera_for_rendering, load_scenes, render_scenes

    wanted = [d.strip() for d in args.detectors.split(",") if d.strip()]
    if not wanted or set(wanted) - set(DETECTORS):
        print(f"--detectors {args.detectors!r}: choose from {', '.join(DETECTORS)}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    if args.data:
        try:
            scenes = load_scenes(args.data)
        except (OSError, ValueError, KeyError) as exc:
            print(f"--data {args.data}: {exc}", file=sys.stderr)
            return 2
    else:
        n = args.scenes if args.scenes is not None else (QUICK_SCENES if args.quick else DEFAULT_SCENES)
        if n < 1:
            print("--scenes must be at least 1", file=sys.stderr)
            return 2
        camera, status = camera_for_rendering(args.camera_from)
        if camera is None:
            return status
        print(f"rendering {n} {args.split} scenes", file=sys.stderr, flush=True)
        scenes = render_scenes(args.split, n, camera, seed=args.seed)
    render_s = time.perf_counter() - t0
    service = Config()
    lay = layout_by_name(scenes.meta["layout"])
    detectors: dict[str, Any] = {}
    if "classical" in wanted:
        detectors["classical"] = ClassicalDetector(lay, service.classical)
    if "learned" in wanted:
        try:
            detectors["learned"] = LearnedDetector(lay, LearnedConfig(model_dir=args.model))
        except (OSError, ValueError) as exc:
            print(f"the learned detector: {exc}", file=sys.stderr)
            return 1
    report: dict[str, Any] = {"detectors": {}}
    for name, det in detectors.items():
        def detect(i: int, det: Any = det) -> list[DetectedObject]:
            return det.detect(scenes.rgb[i], scenes.depth_mm[i], scenes.info(i))

        report["detectors"][name] = evaluate(detect, scenes, service.min_confidence)
    if "learned" in detectors:
        report["detectors"]["learned"]["network_ms"] = network_timing(detectors["learned"], scenes)
    names = [c.name for c in scenes.classes]
    objects = scenes.object_pixels
    need = np.array([visible_min_px(names[int(k)]) for k in scenes.object_class], int).reshape(-1)

    def counts(of: np.ndarray) -> dict[str, int]:
        return {"placed": int(of.sum()), "to_find": int((of & (objects >= need)).sum()),
                "in_view_below_min_px": int((of & (objects > 0) & (objects < need)).sum())}

    report.update({
        "scenes": len(scenes), "split": scenes.meta["split"],
        "objects": {**counts(np.ones(len(objects), bool)),
                    "classes": {name: counts(scenes.object_class == k) for k, name in enumerate(names)}},
        "settings": {"match_distance_m": MATCH_DISTANCE_M, "visible_min_px": {n: visible_min_px(n) for n in names},
                     "min_confidence": service.min_confidence, "seed": scenes.meta["seed"],
                     "start": scenes.meta["start"], "split_seed": scenes.meta["split_seed"],
                     "data": args.data, "camera": scenes.meta["camera"], "randomisation": scenes.meta["randomisation"],
                     "model": str(detectors["learned"].config.folder()) if "learned" in detectors else None,
                     "model_training": detectors["learned"].meta.training if "learned" in detectors else None},
        "command": command_line(), "render_s": render_s, "seconds": time.perf_counter() - t0,
    })  # fmt: skip
    rows = [{"detector": name, "class": cls, "precision": c["precision"], "recall": c["recall"], "matched": c["matched"],
             "false": c["false_detections"], "missed": c["missed"],
             "err_mean_mm": _mm(c["centroid_error_m"]["mean"]), "err_median_mm": _mm(c["centroid_error_m"]["median"]),
             "err_p90_mm": _mm(c["centroid_error_m"]["p90"]), "detect_ms": r["detect_ms"]["median"]}
            for name, r in report["detectors"].items() for cls, c in (("all", r), *r["classes"].items())]  # fmt: skip
    found = ", ".join(f"{c['to_find']} {n} ({visible_min_px(n)} px or more in view)" for n, c in report["objects"]["classes"].items())
    print(f"{len(scenes)} {scenes.meta['split']} scenes, objects to find: {found}; a match within "
          f"{MATCH_DISTANCE_M * 100:.0f} cm")  # fmt: skip
    print_table(rows, list(rows[0]))
    if "learned" in detectors:
        t = report["detectors"]["learned"]["network_ms"]
        print(f"the learned detector's network alone: {t['median']:.1f} ms median, {t['p90']:.1f} ms p90 a "
              f"{t['frame_px'][0]} x {t['frame_px'][1]} frame on {t['threads']} thread(s)")  # fmt: skip
    if args.json:
        write_json(args.json, report)
    return 0


def _mm(value: float | None) -> float | None:
    return None if value is None else value * 1e3
