"""The classical detector on frames the twin renders (the twin's cell; held-out scenes with soles and
boxes), and its parts on hand-made data."""

from __future__ import annotations

import numpy as np
import pytest

from common.layout import PICKING_V1
from proto import DetectedObject, topics
from services.perception.classical import ClassicalConfig, ClassicalDetector, Tracker, fit_sphere, image_fill
from services.perception.config import Config
from tests.fixtures.perception_scenes import scenes
from tests.unit.perception.held_out import score
from tests.unit.perception.synthetic import DOWN, TABLE, depth_of_slabs, project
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
    box = DetectedObject(object_id=-1, class_name="box", confidence=0.9, box_px=(0, 0, 1, 1), centroid_m=(0.0, 0.0, 0.77))
    assert [o.object_id for o in t.assign([obj(0.0), box], 2.1)] == [3, 4]  # another class at the same place: its own track


def test_a_box_and_a_sole_are_found_by_their_tops_and_clutter_is_not_a_box():
    box, sole, clutter = ((0.12, -0.1), (0.16, 0.12, 0.08), 0.4), ((-0.14, -0.08), (0.285, 0.105, 0.012), 2.5), \
        ((-0.2, 0.17), (0.07, 0.06, 0.06), 0.2)  # fmt: skip
    depth = depth_of_slabs([box, sole, clutter])
    rgb = np.full((*depth.shape, 3), (215, 205, 190), np.uint8)  # the pale bench
    for (xy, size, _), colour in ((box, (170, 135, 100)), (sole, (40, 35, 30)), (clutter, (40, 60, 220))):
        u, v = project((*xy, TABLE + size[2]))
        rgb[int(v) - 3:int(v) + 4, int(u) - 3:int(u) + 4] = colour  # the middle of each top; its edges stay pale
    found = {o.class_name: o for o in ClassicalDetector(PICKING_V1).detect(rgb, depth, DOWN) if o.confidence >= 0.5}
    assert set(found) == {"box", "shoe_sole"}, found
    assert np.linalg.norm(np.subtract(found["box"].centroid_m, (*box[0], TABLE + 0.04))) < 0.003
    assert np.allclose(found["box"].size_m, box[1], atol=0.006)
    assert np.linalg.norm(np.subtract(found["shoe_sole"].centroid_m, (*sole[0], TABLE + 0.006))) < 0.003


def test_a_hollow_ring_fills_little_of_its_outline():
    rows, cols = np.nonzero(np.ones((8, 10), bool))
    assert image_fill(rows, cols) == pytest.approx(1.0)
    ring = np.ones((12, 12), bool)
    ring[2:-2, 2:-2] = False  # the worker's tray seen from above: its walls
    assert image_fill(*np.nonzero(ring)) < 0.6


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="radius_m"):
        ClassicalConfig(radius_m=0.0)
    with pytest.raises(ValueError, match="detectors are oracle, classical"):
        Config(detector="yolo")
    with pytest.raises(ValueError, match="box_height_m"):
        ClassicalConfig(box_height_m=(0.14, 0.05))
    with pytest.raises(ValueError, match="sole_max_height_m"):
        ClassicalConfig(sole_max_height_m=0.005)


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


@pytest.mark.skipif(render_error() is not None, reason=f"no renderer: {render_error()}")
def test_apples_soles_and_boxes_of_held_out_scenes_are_found_near_their_centres():
    s = scenes("heldout", 12)
    assert [c.name for c in s.classes] == ["apple", "shoe_sole", "box"]
    near, tallies = score(ClassicalDetector(PICKING_V1), s)
    assert len(near["apple"]) >= 20 and len(near["shoe_sole"]) >= 5 and len(near["box"]) >= 5, {n: len(v) for n, v in near.items()}
    for name, hits in near.items():  # within 1 cm for apples, 1.5 cm for soles and boxes (held_out.TOLERANCE_M)
        assert np.mean(hits) >= 0.85, (name, hits)
        assert tallies[name].summary()["precision"] >= 0.85, (name, tallies[name].summary())
