"""The classical detector on frames the twin renders, and its parts on hand-made data."""

from __future__ import annotations

import numpy as np
import pytest

from proto import DetectedObject, topics
from services.perception.classical import ClassicalConfig, ClassicalDetector, Tracker, fit_sphere
from services.perception.config import Config
from twin.render import render_error


def test_a_sphere_is_fitted_to_the_cap_the_camera_sees():
    rng = np.random.default_rng(0)
    centre, r, eye = np.array([0.3, 0.1, 0.77]), 0.02, np.array([0.0, 1.0, 2.45])
    # Points on the near half of the sphere (facing the camera), with 1 mm of noise.
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    view = (eye - centre) / np.linalg.norm(eye - centre)
    d = d[d @ view > 0.2]
    pts = centre + r * d + rng.normal(0, 0.001, (len(d), 3))
    c, rms = fit_sphere(pts, r, eye)
    assert np.linalg.norm(c - centre) < 0.002 and rms < 0.002
    assert np.linalg.norm(pts.mean(axis=0) - centre) > 0.01  # the points' mean alone is well off


def test_tracks_keep_their_ids_and_new_objects_get_new_ones():
    def obj(x):
        return DetectedObject(object_id=-1, class_name="apple", confidence=0.9, box_px=(0, 0, 1, 1), centroid_m=(x, 0.0, 0.77))

    t = Tracker(gate_m=0.05, forget_s=1.0)
    a = t.assign([obj(0.0), obj(0.3)], 0.0)
    b = t.assign([obj(0.31), obj(0.01), obj(-0.3)], 0.1)  # both moved a little; a third appears
    assert [o.object_id for o in a] == [0, 1]
    assert [o.object_id for o in b] == [1, 0, 2]
    c = t.assign([obj(0.0)], 2.0)  # long unseen: the old tracks are gone
    assert [o.object_id for o in c] == [3]


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="radius_m"):
        ClassicalConfig(radius_m=0.0)
    with pytest.raises(ValueError, match="detectors are oracle, classical"):
        Config(detector="yolo")


@pytest.mark.skipif(render_error() is not None, reason=f"no renderer: {render_error()}")
def test_every_apple_the_camera_sees_is_found_within_1_cm():
    from services.twin.config import Config as TwinConfig
    from services.twin.core import TwinCore

    core = TwinCore(TwinConfig(worker=False, render=True))
    frames: dict[str, object] = {}
    for _ in range(3000):
        for o in core.step():
            if o.stream in (topics.RGB, topics.DEPTH, topics.CAMERA_INFO, topics.SEGMENTATION):
                frames[o.stream.name] = o.msg
        if len(frames) == 4:
            break
    rgb, depth, info, seg = frames["rgb"], frames["depth"], frames["camera_info"], frames["segmentation"]
    found = ClassicalDetector(core.cell.layout).detect(rgb.array(), depth.array(), info)
    # In view: at least 3 pixels of the apple in the renderer's segmentation (ids named by entity).
    ids = {label.class_name: label.id for label in seg.labels}
    pixels = np.bincount(seg.array().ravel(), minlength=max(ids.values()) + 1)
    visible = {oid: np.asarray(obj.entity.pose.p, float) for oid, obj in core.cell.objects.items()
               if f"apple_{oid}" in ids and pixels[ids[f"apple_{oid}"]] >= 3}  # fmt: skip
    assert len(visible) >= 4  # Baxter's body hides the middle of the bench from the camera behind it
    errors = []
    for p in visible.values():
        nearest = min(found, key=lambda o: np.linalg.norm(np.asarray(o.centroid_m) - p))
        errors.append(float(np.linalg.norm(np.asarray(nearest.centroid_m) - p)))
    assert max(errors) < 0.01, errors
    # And nothing else that the service would publish (the reset button, red and low, fits a sphere badly).
    assert len([o for o in found if o.confidence >= Config().min_confidence]) == len(visible)
    for o in found:
        u0, v0, u1, v1 = o.box_px
        assert 0 <= u0 < u1 <= rgb.width_px and 0 <= v0 < v1 <= rgb.height_px and 0 < o.confidence <= 1
