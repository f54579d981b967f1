"""The learned detector's run-time parts on hand-made data: decoding, the 3D centroid, its input, its model folder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from common.layout import PICKING_V1
from proto import CameraInfo, Header, Pose
from services.perception.classical import fit_sphere
from services.perception.config import NEEDS, Config
from services.perception.learned import (
    APPLE, BOX, SHOE_SOLE, InputNormalisation, LearnedConfig, LearnedDetector, ModelMeta, ObjectClass, Peak, decode,
    height_above_bench, local_maxima, locate, network_input, objects_from_outputs,
)
from tests.fixtures.perception_scenes import scenes
from tests.unit.perception.held_out import score
from tests.unit.perception.synthetic import depth_of_slabs
from twin.render import render_error

TABLE = PICKING_V1.table_height_m
# A camera 1 m above the bench top looking straight down (optical z = world -z, optical y = world -y).
DOWN = CameraInfo(header=Header(), camera_id="top", width_px=160, height_px=120, fx_px=200.0, fy_px=200.0,
                  cx_px=80.0, cy_px=60.0,
                  camera_to_parent=Pose(position_m=(0.0, 0.0, TABLE + 1.0), orientation_xyzw=(1.0, 0.0, 0.0, 0.0)))  # fmt: skip


def _depth_of_sphere_on_bench(centre: np.ndarray, radius: float) -> np.ndarray:
    """The depth image (mm) DOWN sees of a sphere resting on the bench top (ray cast per pixel)."""
    u, v = np.meshgrid(np.arange(DOWN.width_px, dtype=float), np.arange(DOWN.height_px, dtype=float))
    rays_cam = np.stack([(u - DOWN.cx_px) / DOWN.fx_px, (v - DOWN.cy_px) / DOWN.fy_px, np.ones_like(u)], axis=-1)
    rot = Rotation.from_quat(DOWN.camera_to_parent.orientation_xyzw).as_matrix()
    eye = np.asarray(DOWN.camera_to_parent.position_m)
    d = rays_cam @ rot.T  # world direction with unit optical z: the ray parameter is the depth
    oc = eye - centre
    a, b, c = (d * d).sum(-1), 2 * (d * oc).sum(-1), oc @ oc - radius**2
    disc = b * b - 4 * a * c
    t_sphere = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
    t_bench = (TABLE - eye[2]) / d[..., 2]
    return np.rint(np.minimum(t_sphere, t_bench) * 1000).astype(np.uint16)


def test_decoding_keeps_local_maxima_above_the_threshold() -> None:
    heat = np.zeros((2, 10, 12), np.float32)
    heat[0, 2, 3], heat[0, 2, 4] = 0.9, 0.8  # a peak and its weaker neighbour (suppressed)
    heat[0, 7, 7] = 0.6
    heat[0, 9, 1] = 0.3  # below the threshold
    heat[1, 2, 3] = 0.7  # another class at the same cell: its own peak
    box = np.zeros((4, 10, 12), np.float32)
    box[:, 2, 3] = (0.25, 0.75, 2.0, 1.0)
    box[:, 7, 7] = (0.5, 0.5, -1.0, 1.0)  # a negative size is no size
    peaks = decode(heat, box, threshold=0.5)
    assert [(p.class_index, round(p.score, 2)) for p in peaks] == [(0, 0.9), (1, 0.7), (0, 0.6)]
    first = peaks[0]
    assert first.centre_px == (13.0, 11.0)  # ((3 + 0.25) * 4, (2 + 0.75) * 4)
    assert first.box_px == (9.0, 9.0, 17.0, 13.0)
    assert peaks[2].box_px == (30.0, 28.0, 30.0, 32.0)
    assert local_maxima(heat)[0, 9, 1] and not local_maxima(heat)[0, 2, 4]
    assert decode(heat, box, threshold=0.95) == []
    with pytest.raises(ValueError, match="box"):
        decode(heat, box[:2], 0.5)


def test_the_centroid_is_the_sphere_fitted_to_the_depth_of_the_box() -> None:
    centre = np.array([0.1, 0.05, TABLE + APPLE.radius_m])
    depth = _depth_of_sphere_on_bench(centre, APPLE.radius_m)
    height, world, valid = height_above_bench(depth, DOWN, TABLE)
    eye = np.asarray(DOWN.camera_to_parent.position_m)
    u, v = 80 + 200 * 0.1 / 0.98, 60 - 200 * 0.05 / 0.98  # the centre's projection (depth 0.98 m)
    r_px = 200 * 0.02 / 0.98
    cfg = LearnedConfig()
    off = 2.5  # the network's box may be off by a few pixels: the connected region still is the apple
    peak = Peak(0, 0.9, (u + off, v), (u + off - r_px, v - r_px, u + off + r_px, v + r_px))
    found = locate(peak, APPLE, world, valid, height, eye, cfg)
    assert found is not None and np.linalg.norm(found.centre_m - centre) < 0.002 and found.size_m == APPLE.size_m
    bench = Peak(0, 0.9, (20.0, 20.0), (16.0, 16.0, 24.0, 24.0))  # nothing in the apple's height band there
    assert locate(bench, APPLE, world, valid, height, eye, cfg) is None
    heat = np.zeros((1, 30, 40), np.float32)
    heat[0, int(v // 4), int(u // 4)] = 0.8
    box = np.zeros((4, 30, 40), np.float32)
    box[:, int(v // 4), int(u // 4)] = (u / 4 % 1, v / 4 % 1, 2 * r_px / 4, 2 * r_px / 4)
    (obj,) = objects_from_outputs(heat, box, [APPLE], world, valid, height, eye, cfg)
    assert obj.class_name == "apple" and obj.confidence == pytest.approx(0.8) and obj.object_id == -1
    assert np.linalg.norm(np.asarray(obj.centroid_m) - centre) < 0.002


@pytest.mark.parametrize(("cls", "size", "yaw", "xy"), [(SHOE_SOLE, SHOE_SOLE.size_m, 0.6, (-0.08, 0.05)),
                                                         (BOX, (0.16, 0.12, 0.08), 2.0, (0.1, -0.05))])  # fmt: skip
def test_a_sole_and_a_box_are_placed_by_their_top_faces(cls: ObjectClass, size: tuple[float, float, float], yaw: float,
                                                        xy: tuple[float, float]) -> None:
    depth = depth_of_slabs([(xy, size, yaw)])
    height, world, valid = height_above_bench(depth, DOWN, TABLE)
    eye = np.asarray(DOWN.camera_to_parent.position_m)
    top = 1.0 - size[2]
    u, v = 80 + 200 * xy[0] / top, 60 - 200 * xy[1] / top
    half = 200 * np.hypot(size[0], size[1]) / 2 / top
    cfg = LearnedConfig()
    truth = np.array([xy[0], xy[1], TABLE + size[2] / 2])  # the middle of the slab
    # The network's box may be a quarter off, its centre beside the object (a sole's waist, a box's
    # corner): the region with most pixels in the box is the object then, gathered whole.
    for centre in ((u, v), (u + half / 2, v + half / 2)):
        peak = Peak(0, 0.9, centre, (centre[0] - half, centre[1] - half, centre[0] + half, centre[1] + half))
        found = locate(peak, cls, world, valid, height, eye, cfg)
        assert found is not None and np.linalg.norm(found.centre_m - truth) < 0.003, (centre, found)
    if cls.shape == "cuboid":  # its size as measured: the points' rectangle, about a pixel (5 mm) short
        assert np.allclose(found.size_m, size, atol=0.008), found.size_m
    else:
        assert found.size_m == cls.size_m
    bench = Peak(0, 0.9, (5.0, 5.0), (1.0, 1.0, 9.0, 9.0))  # nothing above the bench there
    assert locate(bench, cls, world, valid, height, eye, cfg) is None


def test_a_detection_whose_pixels_fit_no_sphere_is_dropped() -> None:
    # Four pixels in a line (the edge of something 14 mm high, from a held-out scene): the sphere fit
    # alone runs off to infinity.
    pts = np.array([[0.1741, -0.3499, 0.7639], [0.1624, -0.3498, 0.764], [0.1507, -0.3497, 0.764], [0.1391, -0.3496, 0.7641]])
    eye = np.array([-0.0198, 1.003, 2.7812])
    world, valid = np.zeros((4, 4, 3)), np.zeros((4, 4), bool)
    world[1], valid[1] = pts, True
    assert np.linalg.norm(fit_sphere(pts, APPLE.radius_m, eye)[0]) > 1.0
    peak = Peak(0, 0.9, (2.0, 2.0), (0.0, 0.0, 4.0, 4.0))
    assert locate(peak, APPLE, world, valid, world[..., 2] - TABLE, eye, LearnedConfig()) is None


def test_the_input_is_colour_height_and_reading() -> None:
    rgb = np.full((4, 6, 3), 255, np.uint8)
    height = np.array([[-1.0, 0.0, 0.04, 0.5, 0.1, 0.0]] * 4)
    valid = np.ones((4, 6), bool)
    valid[0, 0] = False
    x = network_input(rgb, height, valid, InputNormalisation())
    assert x.shape == (5, 4, 6) and x.dtype == np.float32
    np.testing.assert_allclose(x[:3], 2.0)  # (1 - 0.5) / 0.25
    np.testing.assert_allclose(x[3, 1], [-1.0, 0.0, 0.8, 5.0, 2.0, 0.0])  # clipped to [-0.05, 0.25] m, / 0.05 m
    assert x[4, 0, 0] == 0 and x[4].sum() == 23
    with pytest.raises(ValueError, match="registered"):
        network_input(rgb, height[:3], valid[:3], InputNormalisation())
    with pytest.raises(ValueError, match="uint8"):
        network_input(rgb.astype(np.float32), height, valid, InputNormalisation())


def test_model_folders_and_settings_are_checked(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="model.onnx"):
        LearnedDetector(PICKING_V1, LearnedConfig(model_dir=str(tmp_path)))
    meta = ModelMeta(classes=[APPLE, ObjectClass.sphere("plum", 0.025), SHOE_SOLE, BOX], training={"seed": 3})
    (tmp_path / "model.json").write_text(json.dumps(meta.to_dict()))
    again = ModelMeta.load(tmp_path / "model.json")
    assert again.classes == meta.classes and again.training == {"seed": 3}
    (tmp_path / "model.json").write_text(json.dumps({**meta.to_dict(), "format": "other/1"}))
    with pytest.raises(ValueError, match="format"):
        ModelMeta.load(tmp_path / "model.json")
    with pytest.raises(ValueError, match="shape 'sole'"):
        ObjectClass("shoe_sole", "sole", (0.285, 0.105, 0.012))
    with pytest.raises(ValueError, match="size_m"):
        ObjectClass("box", "cuboid", (0.2, 0.15, 0.0))
    # A model.json from before the classes had sizes names a sphere by its radius.
    assert ObjectClass.from_dict({"name": "apple", "shape": "sphere", "radius_m": 0.02}) == APPLE
    with pytest.raises(ValueError, match="peak_threshold"):
        LearnedConfig(peak_threshold=1.5)
    with pytest.raises(ValueError, match="min_points"):
        LearnedConfig(min_points=2)
    assert Config(detector="learned").learned.folder().name == "model"
    assert NEEDS["learned"] == ("rgb", "depth", "camera_info")


@pytest.mark.skipif(render_error() is not None, reason=f"no renderer: {render_error()}")
def test_the_shipped_model_finds_the_objects_of_held_out_scenes_near_their_centres() -> None:
    s = scenes("heldout", 12)
    det = LearnedDetector(PICKING_V1)  # the shipped model
    assert "perception train" in det.meta.training["command"] and isinstance(det.meta.training["seed"], int)
    assert [c.name for c in det.classes] == [c.name for c in s.classes] == ["apple", "shoe_sole", "box"]
    near, tallies = score(det, s)
    assert len(near["apple"]) >= 20 and len(near["shoe_sole"]) >= 5 and len(near["box"]) >= 5
    for name, hits in near.items():  # within 1 cm for apples, 1.5 cm for soles and boxes (held_out.TOLERANCE_M)
        assert np.mean(hits) >= (0.9 if name == "apple" else 0.8), (name, hits)
        r = tallies[name].summary()
        assert r["recall"] >= 0.8 and r["precision"] >= 0.85 and r["centroid_error_m"]["median"] < 0.01, (name, r)
