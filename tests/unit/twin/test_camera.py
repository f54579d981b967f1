"""The camera twin: a known 3D point projects to the right pixel, with the right depth and label."""

from __future__ import annotations

import numpy as np
import pytest

from twin.render import render_error

pytestmark = pytest.mark.skipif(render_error() is not None, reason=f"no renderer: {render_error()}")


@pytest.fixture
def scene_with_ball():
    from twin.scenes.build import add_sphere, new_scene

    scene = new_scene(render=True)
    centre = np.array([0.1, -0.2, 0.9])
    add_sphere(scene, "ball", 0.05, tuple(centre), color=(1.0, 0.0, 0.0, 1.0), render=True, mass_kg=0.1)
    return scene, centre


def _project(info, world_from_optical: np.ndarray, p: np.ndarray) -> tuple[float, float, float]:
    pc = np.linalg.inv(world_from_optical) @ np.append(p, 1.0)
    uvw = info.matrix() @ pc[:3]
    return uvw[0] / uvw[2], uvw[1] / uvw[2], pc[2]


def test_a_known_point_projects_to_its_pixel_with_its_depth_and_label(scene_with_ball):
    import proto
    from twin.camera import CameraTwin
    from twin.camera_config import CameraConfig

    scene, centre = scene_with_ball
    cam = CameraTwin(scene, CameraConfig(width_px=320, height_px=240))
    scene.update_render()
    frame = cam.capture()
    info = cam.info(proto.Header())
    T = np.array(cam.world_from_optical())
    # The camera info's pose is the same transform as the one used here.
    p = info.camera_to_parent
    assert np.allclose(p.position_m, T[:3, 3])
    u, v, z = _project(info, T, centre)
    assert 0 <= u < 320 and 0 <= v < 240
    # The sphere's front surface along the ray through its centre is nearer than its centre by ~r.
    assert frame.depth_mm[int(v), int(u)] == pytest.approx((z - 0.05) * 1000.0, abs=4.0)
    ball_id = {label.class_name: label.id for label in frame.labels}["ball"]
    assert frame.ids[int(v), int(u)] == ball_id
    r, g, b = frame.rgb[int(v), int(u)].astype(int)
    assert r > 100 and g < 40 and b < 40  # red
    # A pixel far from the ball does not see it.
    assert frame.ids[5, 5] != ball_id


def test_the_optical_frame_is_right_handed_and_looks_at_the_target():
    from twin.camera import look_at
    from twin.camera_config import CameraConfig

    cfg = CameraConfig()
    pose = look_at(np.array(cfg.eye_m), np.array(cfg.target_m)).to_transformation_matrix()
    r = pose[:3, :3]
    assert np.linalg.det(r) == pytest.approx(1.0)
    forward = np.array(cfg.target_m) - np.array(cfg.eye_m)
    assert np.allclose(r[:, 0], forward / np.linalg.norm(forward), atol=1e-6)


def _pictures(scene, config, shader_dir):
    from twin.camera import CameraTwin

    cam = CameraTwin(scene, config, shader_dir=shader_dir)
    scene.update_render()
    frame = cam.capture()
    cam.camera.entity.remove_from_scene()
    return frame


def _assert_same_pictures(ours, theirs) -> None:
    assert np.array_equal(ours.depth_mm, theirs.depth_mm) and np.array_equal(ours.ids, theirs.ids)
    diff = np.abs(ours.rgb.astype(int) - theirs.rgb.astype(int))
    # The same shading model, compiled apart: at most a level of rounding apart, on a few pixels.
    assert diff.max() <= 1 and (diff > 0).mean() < 0.01, (diff.max(), (diff > 0).mean())


def test_the_cameras_shader_draws_the_cell_as_sapiens_minimal_shader_does():
    """The project's one-pass shader (``twin/shaders/rgbd``) against SAPIEN's own "minimal" shader on the
    default cell: Baxter, the bench, the apples and the worker, under the cell's ambient, directional and
    point lights."""
    from twin.camera import SAPIEN_MINIMAL_DIR, SHADER_DIR
    from twin.camera_config import CameraConfig
    from twin.scenes import build_scene

    cell = build_scene("picking-v1", robot="baxter", render=True, seed=0)
    config = CameraConfig(width_px=320, height_px=240, eye_m=(0.0, 1.0, 2.8))
    ours, theirs = _pictures(cell.scene, config, SHADER_DIR), _pictures(cell.scene, config, SAPIEN_MINIMAL_DIR)
    assert len({label.class_name for label in ours.labels}) > 20  # the robot's links, apples, bench, ...
    _assert_same_pictures(ours, theirs)


def test_the_cameras_shader_lights_a_stretched_shiny_mesh_as_sapiens_does(tmp_path):
    """Normals under a non-uniform scale (the shader's cofactor matrix against SAPIEN's inverse
    transpose) and a metallic, smooth, emissive material, seen close up under a near point light."""
    import sapien

    from twin.camera import SAPIEN_MINIMAL_DIR, SHADER_DIR
    from twin.camera_config import CameraConfig
    from twin.scenes.build import new_scene

    # A UV sphere as an OBJ file, stretched to an ellipsoid by the visual's scale.
    rows, cols = 16, 32
    verts = [(np.sin(np.pi * i / rows) * np.cos(2 * np.pi * j / cols), np.sin(np.pi * i / rows) * np.sin(2 * np.pi * j / cols),
              np.cos(np.pi * i / rows)) for i in range(rows + 1) for j in range(cols)]  # fmt: skip
    faces = []
    for i in range(rows):
        for j in range(cols):
            a, b, c, d = i * cols + j, i * cols + (j + 1) % cols, (i + 1) * cols + j, (i + 1) * cols + (j + 1) % cols
            faces += [(a, c, b), (b, c, d)]
    obj = tmp_path / "sphere.obj"
    obj.write_text("".join(f"v {x} {y} {z}\nvn {x} {y} {z}\n" for x, y, z in verts)
                   + "".join(f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}\n" for a, b, c in faces))  # fmt: skip
    scene = new_scene(render=True)
    scene.add_point_light([0.3, -0.4, 1.3], [2.0, 1.5, 1.0])
    shiny = sapien.render.RenderMaterial(base_color=[0.2, 0.5, 0.8, 1.0], roughness=0.25, metallic=0.6, specular=0.9)
    shiny.emission = [0.05, 0.0, 0.02, 1.0]
    b = scene.create_actor_builder()
    b.add_visual_from_file(str(obj), scale=[0.25, 0.1, 0.15], material=shiny)
    body = b.build_kinematic(name="ellipsoid")
    body.set_pose(sapien.Pose([0.0, -0.2, 0.9], [0.92, 0.2, 0.3, 0.1]))
    config = CameraConfig(width_px=160, height_px=120, eye_m=(0.0, 0.3, 1.4), target_m=(0.0, -0.2, 0.9))
    ours, theirs = _pictures(scene, config, SHADER_DIR), _pictures(scene, config, SAPIEN_MINIMAL_DIR)
    seen = ours.ids == {label.class_name: label.id for label in ours.labels}["ellipsoid"]
    assert seen.mean() > 0.1 and np.ptp(ours.rgb[seen].astype(int)) > 80  # lit across, highlights and shade
    _assert_same_pictures(ours, theirs)
