"""Scoring a detector on rendered held-out scenes, per class, for the perception tests."""

from __future__ import annotations

from typing import Any

import numpy as np

from services.perception.config import Config
from services.perception.evaluate import Tally, match_scene, visible_min_px

TOLERANCE_M = {"apple": 0.01, "shoe_sole": 0.015, "box": 0.015}
"""How near the truth a detection's centroid must be, per class: the apples' 1 cm, and for soles and
boxes (their centre found from a face of 100-300 pixels of 1.2 cm at the cell's camera) 1.5 cm."""


def score(detector: Any, s: Any) -> tuple[dict[str, list[bool]], dict[str, Tally]]:
    """Per class of the scenes ``s``: for each object in view (an apple all of it, 9 px; a sole or a box
    by its class's ``VISIBLE_MIN_PX``), whether a detection of its class the service would publish lies
    within ``TOLERANCE_M``; and the evaluation's tally."""
    names = [c.name for c in s.classes]
    min_confidence = Config().min_confidence
    near: dict[str, list[bool]] = {n: [] for n in names}
    tallies = {n: Tally() for n in names}
    for i in range(len(s)):
        found = [o for o in detector.detect(s.rgb[i], s.depth_mm[i], s.info(i)) if o.confidence >= min_confidence]
        o = s.objects_of(i)
        for k, name in enumerate(names):
            mine, theirs = o[s.object_class[o] == k], [f for f in found if f.class_name == name]
            tallies[name].add(match_scene(theirs, names, s.object_centre_m[mine], s.object_class[mine], s.object_pixels[mine]))
            centres = np.array([f.centroid_m for f in theirs]).reshape(-1, 3)
            for j in mine[s.object_pixels[mine] >= max(9 if name == "apple" else 0, visible_min_px(name))]:
                d = np.linalg.norm(centres - s.object_centre_m[j], axis=1).min() if len(centres) else np.inf
                near[name].append(bool(d < TOLERANCE_M[name]))
    return near, tallies
