"""Randomised twin scenes: their labels agree with the geometry, splits differ, a scene is reproducible."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from common.layout import PICKING_V1
from services.perception import scenes as scenes_module
from services.perception.scenes import (
    HELD_OUT, SPLITS, TRAINING, Randomisation, Rect, SceneRenderer, clutter_colour, fixture_footprints, free_spot, load_scenes,
    save_scenes,
)
from tests.fixtures.perception_scenes import DEPLOY, renderer, scenes
from twin.render import render_error

needs_renderer = pytest.mark.skipif(render_error() is not None, reason=f"no renderer: {render_error()}")


def test_held_out_ranges_reach_outside_the_training_ones() -> None:
    assert {s.seed for s in SPLITS.values()} == {101, 202, 303}
    assert SPLITS["heldout"].randomisation is HELD_OUT and SPLITS["train"].randomisation is SPLITS["val"].randomisation
    assert HELD_OUT.ambient[0] < TRAINING.ambient[0] and HELD_OUT.ambient[1] > TRAINING.ambient[1]
    assert HELD_OUT.directional[1] > TRAINING.directional[1] and HELD_OUT.light_tint > TRAINING.light_tint
    assert HELD_OUT.camera_shift_m > TRAINING.camera_shift_m and HELD_OUT.camera_tilt_deg > TRAINING.camera_tilt_deg
    assert HELD_OUT.boxes[1] > TRAINING.boxes[1] and HELD_OUT.depth_noise_mm[1] > TRAINING.depth_noise_mm[1]
    assert SPLITS["heldout"].worker_population_seed != SPLITS["train"].worker_population_seed
    with pytest.raises(ValueError, match="ambient"):
        Randomisation(ambient=(0.6, 0.2))
    with pytest.raises(ValueError, match="at most"):
        Randomisation(apples=(1, 50))
    with pytest.raises(ValueError, match="at most"):
        Randomisation(soles=(0, 5))
    assert HELD_OUT.sole_colour_jitter > TRAINING.sole_colour_jitter and HELD_OUT.box_colour_jitter > TRAINING.box_colour_jitter


def test_task_boxes_are_wider_than_any_clutter_box_and_drawn_in_other_colours() -> None:
    for r in (TRAINING, HELD_OUT):
        assert min(min(size[:2]) for size in r.box_sizes_m) >= 0.12 > 0.1 > 2 * r.box_half_size_m[1]
        assert all(0.07 <= size[2] <= 0.12 for size in r.box_sizes_m)
    with pytest.raises(ValueError, match="wider than the largest clutter box"):
        Randomisation(box_half_size_m=(0.012, 0.07))
    rng = np.random.default_rng(0)
    colours = np.array([clutter_colour(rng, TRAINING) for _ in range(200)])
    gaps = np.abs(colours[:, None, :] - np.asarray(TRAINING.box_colours)[None]).max(axis=2)
    assert (gaps >= TRAINING.clutter_colour_gap).mean() > 0.99


def test_footprints_keep_their_gaps_and_stay_on_the_bench() -> None:
    a = Rect((0.0, 0.0), (0.1, 0.02), 0.0)
    assert a.overlaps(Rect((0.0, 0.05), (0.1, 0.02), 0.0), gap_m=0.02)  # 1 cm apart
    assert not a.overlaps(Rect((0.0, 0.05), (0.1, 0.02), 0.0), gap_m=0.005)
    assert not a.overlaps(Rect((0.2, 0.12), (0.1, 0.02), np.pi / 4), gap_m=0.0)  # turned, beyond its end
    assert a.overlaps(Rect((0.15, 0.1), (0.1, 0.02), np.pi / 4), gap_m=0.0)  # turned, its corner over it
    assert a.overlaps(Rect((0.0, 0.0), (0.01, 0.2), np.pi / 2), gap_m=0.0)
    rng, taken = np.random.default_rng(1), []
    keep_out = fixture_footprints(PICKING_V1)
    (sx, sy) = PICKING_V1.bench_size_m[:2]
    for _ in range(3):  # soles
        rect = free_spot(PICKING_V1, rng, (0.1425, 0.0525), taken, keep_out, in_areas=True, full_turn=True)
        assert rect is not None
        assert (np.abs(rect.corners()) <= (sx / 2 - 0.01, sy / 2 - 0.01)).all()
        assert not any(rect.overlaps(t, scenes_module.OBJECT_GAP_M - 1e-9) for t in taken)
        assert not any(rect.overlaps(k, scenes_module.FIXTURE_GAP_M - 1e-9) for k in keep_out)
        assert any(ar.contains_xy(*rect.centre_xy_m) for ar in PICKING_V1.areas)
        taken.append(rect)


def test_without_a_renderer_the_reason_is_given(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(scenes_module, "render_error_message", lambda: "no Vulkan device. Install lavapipe")
    with pytest.raises(RuntimeError, match="cannot render: no Vulkan device"):
        SceneRenderer(SPLITS["train"], scenes_module.camera_from(str(DEPLOY)))
    monkeypatch.setattr(scenes_module, "render_error_message", lambda: None)
    with pytest.raises(ValueError, match="classes scenes can hold are apple, shoe_sole, box"):
        SceneRenderer(SPLITS["train"], scenes_module.camera_from(str(DEPLOY)), classes=("apple", "plum"))


@needs_renderer
def test_labels_agree_with_the_scene_geometry() -> None:
    s = scenes("heldout", 12)
    assert len(s) == 12 and s.rgb.shape == (12, 240, 320, 3) and s.depth_mm.dtype == np.uint16
    offsets = []
    apple = [c.name for c in s.classes].index("apple")
    for i in range(len(s)):
        info = s.info(i)
        rot = Rotation.from_quat(info.camera_to_parent.orientation_xyzw).as_matrix()
        for j in s.objects_of(i)[s.object_class[s.objects_of(i)] == apple]:
            p = rot.T @ (s.object_centre_m[j] - np.asarray(info.camera_to_parent.position_m))
            u, v = info.fx_px * p[0] / p[2] + info.cx_px, info.fy_px * p[1] / p[2] + info.cy_px
            if s.object_pixels[j] >= 9:  # (nearly) all of an apple in view
                u0, v0, u1, v1 = s.object_box_px[j]
                assert u0 <= u + 0.5 <= u1 and v0 <= v + 0.5 <= v1
                offsets.append(np.hypot(*(s.object_centre_px[j] - (u + 0.5, v + 0.5))))
                # The depth there is the apple's near side: between 0 and 1 radius closer than its centre.
                d = s.depth_mm[i][int(v + 0.5), int(u + 0.5)] / 1000.0
                assert p[2] - 0.025 < d < p[2] - 0.01
            elif s.object_pixels[j] == 0:
                assert np.isnan(s.object_box_px[j]).all()
    # Its pixels' mean is its centre's projection: the intrinsics put pixel u's centre at u (half a pixel
    # off, as SAPIEN's own matrix has it, the offsets would be 0.7 px).
    assert len(offsets) >= 20 and np.median(offsets) < 0.2
    # The camera moves by up to the held-out jitter around the cell's camera, and from scene to scene.
    eye = np.asarray(s.meta["camera"]["eye_m"])
    assert (np.abs(s.camera_pose[:, :3] - eye) <= HELD_OUT.camera_shift_m + 1e-6).all()
    assert np.ptp(s.camera_pose[:, :3], axis=0).min() > 0.01


@needs_renderer
def test_soles_lie_flat_and_boxes_stand_on_the_bench() -> None:
    s = scenes("heldout", 12)
    names = [c.name for c in s.classes]
    table = PICKING_V1.table_height_m
    sole, box = s.object_class == names.index("shoe_sole"), s.object_class == names.index("box")
    assert sole.sum() >= 6 and box.sum() >= 6
    # A sole's centre is half its 12 mm up; a box's half one of the boxes' heights.
    np.testing.assert_allclose(s.object_centre_m[sole, 2], table + 0.006, atol=1e-5)
    heights = sorted({size[2] for size in HELD_OUT.box_sizes_m})
    assert all(min(abs(2 * (z - table) - h) for h in heights) < 1e-5 for z in s.object_centre_m[box, 2])
    # Soles lie in the task areas; seen whole, a sole covers more pixels than an apple does many times over.
    assert all(any(a.contains_xy(*c[:2]) for a in PICKING_V1.areas) for c in s.object_centre_m[sole])
    assert np.median(s.object_pixels[sole]) > 100 and np.median(s.object_pixels[box]) > 80
    # Each object's depth in the middle of its pixels is its top: a sole's 12 mm over the bench, a box's
    # its height (the median of the depth pixels' heights, back-projected).
    from services.perception.learned import height_above_bench

    for i in range(len(s)):
        height, _, _ = height_above_bench(s.depth_mm[i], s.info(i), table)
        for j in s.objects_of(i):
            if (sole[j] or box[j]) and s.object_pixels[j] >= 80:
                u, v = (int(c) for c in s.object_centre_px[j])
                top = 2 * (s.object_centre_m[j, 2] - table)
                assert abs(np.median(height[v - 1:v + 2, u - 1:u + 2]) - top) < 0.012, (names[s.object_class[j]], i, j)


@needs_renderer
def test_a_scene_is_the_same_whenever_it_is_rendered_and_files_keep_it(tmp_path: Path) -> None:
    first = scenes("heldout", 12)
    again = renderer("heldout").render(5)  # after scenes 0 to 11: nothing of them is left in it
    assert np.array_equal(again.rgb, first.rgb[5]) and np.array_equal(again.depth_mm, first.depth_mm[5])
    assert not np.array_equal(first.rgb[5], first.rgb[4])
    assert [o.pixels for o in again.objects] == first.object_pixels[first.objects_of(5)].tolist()
    path = save_scenes(first.subset([2, 5]), tmp_path / "two.npz")
    loaded = load_scenes(path)
    assert len(loaded) == 2 and np.array_equal(loaded.rgb[1], first.rgb[5])
    assert loaded.object_scene.tolist() == [0] * len(first.objects_of(2)) + [1] * len(first.objects_of(5))
    assert [c.name for c in loaded.classes] == ["apple", "shoe_sole", "box"] and loaded.meta["split"] == "heldout"
    np.savez(tmp_path / "other.npz", meta=np.array('{"format": "other/1"}'))
    with pytest.raises(ValueError, match="format 'other/1'"):
        load_scenes(tmp_path / "other.npz")


def test_the_dataset_command_refuses_bad_requests(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from common.cli import main as hrcell

    assert hrcell(["perception", "dataset", "--scenes", "0", "--out", str(tmp_path / "x.npz")]) == 2
    assert hrcell(["perception", "dataset", "--camera-from", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "x.npz")]) == 2
    assert "--camera-from" in capsys.readouterr().err and not (tmp_path / "x.npz").exists()
