"""The safety service's model of the robot (``services.safety.robot``): its capsules enclose the collision
shapes, sit where the twin puts the links, and move with the velocities of finite differences; a mesh link
is measured as its convex hull."""

from __future__ import annotations

import numpy as np
import pytest

from common.geometry import point_segment_distance
from common.layout import PICKING_V1
from services.safety.robot import RobotGeometry
from twin.robots import robot_spec


@pytest.fixture(scope="module")
def baxter():
    spec = robot_spec("baxter")
    return spec, RobotGeometry.from_spec(spec, PICKING_V1)


def test_each_box_and_cylinder_of_the_arms_lies_inside_its_capsule(baxter):
    """Every corner of a box and every rim point of a cylinder of the URDF lies within its capsule."""
    import coal

    spec, geometry = baxter
    geometry.set_arm("left", np.zeros(7))
    geometry.set_arm("right", np.zeros(7))
    geometry.update()
    checked = 0
    for side in ("left", "right"):
        shapes = geometry.shapes(side)
        for obj in geometry.geometry.geometryObjects:
            link = geometry.model.frames[obj.parentFrame].name
            if link not in shapes.links:
                continue
            shape = obj.geometry
            if isinstance(shape, coal.Box):
                h = np.asarray(shape.halfSide)
                local = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * h
            elif isinstance(shape, coal.Cylinder):
                ring = np.linspace(0, 2 * np.pi, 16, endpoint=False)
                rim = np.column_stack([np.cos(ring), np.sin(ring), np.zeros(16)]) * shape.radius
                local = np.concatenate([rim + [0, 0, -shape.halfLength], rim + [0, 0, shape.halfLength]])
            else:
                continue
            placement = geometry.data.oMi[obj.parentJoint] * obj.placement
            world = (local @ np.asarray(placement.rotation).T + placement.translation) @ geometry.base_rotation.T
            world += geometry.base_translation
            # The capsules of this link: the point must be inside one of them.
            rows = [i for i, name in enumerate(shapes.links) if name == link]
            inside = np.min(
                [point_segment_distance(world, shapes.a_m[i], shapes.b_m[i]) - shapes.radius_m[i] for i in rows], axis=0
            )
            assert np.all(inside <= 1e-9), (link, inside.max())
            checked += 1
    assert checked >= 30  # both arms' cylinders and finger boxes


@pytest.mark.parametrize("uid", ["baxter", "yumi"])
def test_links_stand_where_the_twin_puts_them(uid):
    """Forward kinematics placed by ``twin_base_pose`` gives every link the pose the twin's SAPIEN
    articulation has at the same joint values (the twin's own ``place_robot``)."""
    from twin.scenes import build_scene

    spec = robot_spec(uid)
    geometry = RobotGeometry.from_spec(spec, PICKING_V1)
    cell = build_scene("picking-v1", robot=uid, render=False, seed=0)
    articulation = cell.articulation
    names = [j.name for j in articulation.get_active_joints()]
    qpos = np.array(articulation.get_qpos())
    rng = np.random.default_rng(5)
    for side, arm in spec.arms.items():
        q = rng.uniform(arm.lower_rad, arm.upper_rad)
        geometry.set_arm(side, q)
        for name, value in zip(arm.joint_names, q):
            qpos[names.index(name)] = value
    articulation.set_qpos(qpos)
    geometry.update()
    compared = 0
    for link in articulation.get_links():
        rotation, translation = geometry.link_pose(link.name)
        pose = link.entity_pose
        assert np.linalg.norm(np.asarray(pose.p) - translation) < 1e-5, link.name
        w, x, y, z = pose.q
        sapien_rot = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])  # fmt: skip
        assert np.abs(sapien_rot - rotation).max() < 1e-5, link.name
        compared += 1
    assert compared > 20


def test_end_point_velocities_agree_with_finite_differences(baxter):
    spec, geometry = baxter
    rng = np.random.default_rng(6)
    arm = spec.arms["left"]
    q = rng.uniform(arm.lower_rad, arm.upper_rad) * 0.8
    qd = rng.uniform(-1, 1, 7)
    dt = 1e-6
    geometry.set_arm("left", q, qd)
    geometry.update()
    now = geometry.shapes("left")
    geometry.set_arm("left", q + qd * dt, qd)
    geometry.update()
    later = geometry.shapes("left")
    np.testing.assert_allclose(now.va_m_s, (later.a_m - now.a_m) / dt, atol=1e-4)
    np.testing.assert_allclose(now.vb_m_s, (later.b_m - now.b_m) / dt, atol=1e-4)
    assert np.abs(now.vb_m_s).max() > 0.1  # the arm does move


def test_shapes_are_grouped_by_arm_joint_and_leave_the_body_out(baxter):
    spec, geometry = baxter
    geometry.update()
    shapes = geometry.shapes("left")
    assert set(shapes.bodies) <= set(spec.arms["left"].joint_names)
    assert not any(link in ("torso", "pedestal", "head", "screen") for link in shapes.links)
    # The fingers are part of the wrist's body; each body's columns name only its own shapes.
    assert shapes.bodies[shapes.links.index("l_gripper_l_finger_tip")] == "left_w2"
    for body, columns in zip(shapes.body_names, shapes.body_columns):
        assert {shapes.bodies[c] for c in columns if c >= 0} == {body}


def _box_stl(path, half) -> None:
    """An ASCII STL of an axis-aligned box of half sizes ``half``, centred on the origin."""
    hx, hy, hz = half
    v = np.array([[x, y, z] for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, hz)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    lines = ["solid box"]
    for a, b, c, d in quads:
        for tri in ((a, b, c), (a, c, d)):
            lines += ["facet normal 0 0 0", " outer loop"] + [f"  vertex {' '.join(map(str, v[i]))}" for i in tri]
            lines += [" endloop", "endfacet"]
    path.write_text("\n".join(lines + ["endsolid box"]) + "\n")


def test_a_mesh_link_is_measured_as_its_convex_hull(tmp_path):
    """A one-joint arm whose link is a mesh box 0.4 x 0.2 x 0.2 m: the core measures the worker's hand
    against its convex hull (coal), at the analytic box distance, and reports that link."""
    from proto import Flag, Header, JointState, Skeleton, SkeletonJoint
    from services.safety.config import Config, HumanConfig, LimbCapsule, SeparationConfig
    from services.safety.core import SafetyCore

    _box_stl(tmp_path / "box.stl", (0.2, 0.1, 0.1))
    (tmp_path / "arm.urdf").write_text(f"""<robot name="onejoint">
  <link name="base"/>
  <link name="beam"><collision><origin xyz="0.3 0 0"/><geometry><mesh filename="{tmp_path / 'box.stl'}"/></geometry>
  </collision></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="beam"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
</robot>""")
    geometry = RobotGeometry(str(tmp_path / "arm.urdf"), {"left": ("j1",)})
    geometry.set_arm("left", [0.0])
    geometry.update()
    shapes = geometry.shapes("left")
    assert shapes.links == () and [h.link for h in shapes.hulls] == ["beam"]
    hand = [LimbCapsule("hand_left", "wrist_left", "hand_tip_left", 0.02)]
    core = SafetyCore(Config(arms=["left"], human=HumanConfig(limbs=hand),
                             separation=SeparationConfig(directional_speeds=False)), geometry)  # fmt: skip
    # The hand hangs above the beam's far end, its tip 0.27 m above the top face (z = 0.1).
    joints = [SkeletonJoint(name="wrist_left", xyz_m=(0.45, 0.0, 0.55)),
              SkeletonJoint(name="hand_tip_left", xyz_m=(0.45, 0.0, 0.37))]  # fmt: skip
    turning = JointState(header=Header(), arm="left", names=["j1"], position_rad=[0.0], velocity_rad_s=[0.5])
    for k in range(3):
        core.on_skeleton(Skeleton(header=Header(), joints=joints), k / 30)
        core.on_joint_state(turning, k / 30)
    (v,) = core.evaluate(2 / 30)
    assert v.closest_robot_link == "beam" and v.closest_human_link == "hand_left"
    assert v.min_distance_m == pytest.approx(0.37 - 0.1 - 0.02, abs=1e-6)
    # The beam turns at 0.5 rad/s about z: its point under the hand (0.45 m out) moves at 0.225 m/s.
    assert v.robot_speed_m_s == pytest.approx(0.5 * 0.45, abs=1e-3)
    # S_p = 0.2 v_r + 0.055 = 0.1 m (the hand is still): 0.15 m beyond it, half the slow-down band.
    assert v.protective_distance_m == pytest.approx(0.2 * v.robot_speed_m_s + 0.055)
    assert v.flag is Flag.SLOW and v.speed_scale == pytest.approx((v.min_distance_m - v.protective_distance_m) / 0.3)
