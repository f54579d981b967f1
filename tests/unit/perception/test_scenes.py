"""Randomised twin scenes: their labels agree with the geometry, splits differ, a scene is reproducible."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.perception import scenes as scenes_module
from services.perception.scenes import HELD_OUT, SPLITS, TRAINING, Randomisation, SceneRenderer, load_scenes, save_scenes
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


def test_without_a_renderer_the_reason_is_given(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(scenes_module, "render_error_message", lambda: "no Vulkan device. Install lavapipe")
    with pytest.raises(RuntimeError, match="cannot render: no Vulkan device"):
        SceneRenderer(SPLITS["train"], scenes_module.camera_from(str(DEPLOY)))


@needs_renderer
def test_labels_agree_with_the_scene_geometry() -> None:
    s = scenes("heldout", 12)
    assert len(s) == 12 and s.rgb.shape == (12, 240, 320, 3) and s.depth_mm.dtype == np.uint16
    offsets = []
    for i in range(len(s)):
        info = s.info(i)
        rot = Rotation.from_quat(info.camera_to_parent.orientation_xyzw).as_matrix()
        for j in s.objects_of(i):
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
    assert loaded.classes[0].name == "apple" and loaded.meta["split"] == "heldout"
    np.savez(tmp_path / "other.npz", meta=np.array('{"format": "other/1"}'))
    with pytest.raises(ValueError, match="format 'other/1'"):
        load_scenes(tmp_path / "other.npz")


def test_the_dataset_command_refuses_bad_requests(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from common.cli import main as hrcell

    assert hrcell(["perception", "dataset", "--scenes", "0", "--out", str(tmp_path / "x.npz")]) == 2
    assert hrcell(["perception", "dataset", "--camera-from", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "x.npz")]) == 2
    assert "--camera-from" in capsys.readouterr().err and not (tmp_path / "x.npz").exists()
