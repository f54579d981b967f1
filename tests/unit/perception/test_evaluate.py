"""The evaluation's matching rule on hand-made detections, and ``hrcell perception eval --quick``'s report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from common.cli import main as hrcell
from proto import DetectedObject
from services.perception.evaluate import VISIBLE_MIN_PX, Tally, match_scene
from twin.render import render_error


def _found(*centres: tuple[float, float, float], cls: str = "apple") -> list[DetectedObject]:
    return [DetectedObject(object_id=-1, class_name=cls, confidence=0.9, box_px=(0, 0, 1, 1), centroid_m=c) for c in centres]


def test_detections_match_the_nearest_true_object_within_2_cm() -> None:
    truth = np.array([[0.0, 0.0, 0.77], [0.1, 0.0, 0.77], [0.2, 0.0, 0.77], [0.3, 0.0, 0.77], [0.4, 0.0, 0.77]])
    classes = np.zeros(5, int)
    pixels = np.array([12, 12, 3, 0, 12])  # #2 barely in view, #3 hidden
    found = _found((0.005, 0.0, 0.77),   # #0, 5 mm off
                   (0.0, 0.012, 0.77),   # also nearest #0, but #0 is taken: a false detection
                   (0.1, 0.0, 0.785),    # #1, 15 mm off
                   (0.2, 0.0, 0.77),     # #2: in view by 3 px, not counted either way
                   (0.3, 0.0, 0.77),     # #3 hidden: no true object to find there, a false detection
                   (0.43, 0.0, 0.77))    # 3 cm from #4: too far, so #4 is missed
    t = match_scene(found, ["apple"], truth, classes, pixels)
    assert (t.matched, t.false, t.missed, t.ignored) == (2, 3, 1, 1)
    assert t.errors_m == pytest.approx([0.005, 0.015])
    s = t.summary()
    assert s["precision"] == pytest.approx(2 / 5) and s["recall"] == pytest.approx(2 / 3)
    assert s["centroid_error_m"]["median"] == pytest.approx(0.01) and s["centroid_error_m"]["n"] == 2
    # Another class at the right place matches nothing.
    other = match_scene(_found((0.0, 0.0, 0.77), cls="shoe_sole"), ["apple"], truth, classes, pixels)
    assert (other.matched, other.false, other.missed) == (0, 1, 3)
    # A sole or a box must be in view by its class's share: a box seen by 30 px is a sliver of it.
    names = ["apple", "shoe_sole", "box"]
    boxes = np.array([[0.0, 0.0, 0.8], [0.3, 0.0, 0.8]])
    seen = match_scene(_found((0.0, 0.0, 0.8), (0.3, 0.01, 0.8), cls="box"), names, boxes, np.array([2, 2]),
                       np.array([30, VISIBLE_MIN_PX["box"]]))  # fmt: skip
    assert (seen.matched, seen.false, seen.missed, seen.ignored) == (1, 0, 0, 1)
    assert VISIBLE_MIN_PX["apple"] == 5 and VISIBLE_MIN_PX["shoe_sole"] > VISIBLE_MIN_PX["box"] > 5
    empty = Tally().summary()
    assert empty["precision"] is None and empty["recall"] is None and empty["centroid_error_m"]["median"] is None


@pytest.mark.skipif(render_error() is not None, reason=f"no renderer: {render_error()}")
def test_the_quick_evaluation_reports_both_detectors(tmp_path: Path) -> None:
    out = tmp_path / "eval.json"
    assert hrcell(["perception", "eval", "--quick", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["split"] == "heldout" and report["scenes"] == 40
    assert set(report["detectors"]) == {"classical", "learned"}
    classes = report["objects"]["classes"]
    assert set(classes) == {"apple", "shoe_sole", "box"} and all(c["to_find"] > 0 for c in classes.values())
    assert sum(c["to_find"] for c in classes.values()) == report["objects"]["to_find"]
    for name, r in report["detectors"].items():
        for cls, c in (("all", r), *r["classes"].items()):
            assert 0 <= c["precision"] <= 1 and 0 <= c["recall"] <= 1, (name, cls)
            assert set(c["centroid_error_m"]) >= {"mean", "median", "p90"}
            assert 0 <= c["centroid_error_m"]["median"] <= c["centroid_error_m"]["p90"] <= 0.02
            assert c["matched"] + c["missed"] == (report["objects"] if cls == "all" else classes[cls])["to_find"]
    assert 0 < report["detectors"]["learned"]["network_ms"]["median"] < 100
    settings = report["settings"]
    assert settings["match_distance_m"] == 0.02 and settings["split_seed"] == 303
    assert settings["model_training"]["seed"] is not None and "command" in settings["model_training"]
