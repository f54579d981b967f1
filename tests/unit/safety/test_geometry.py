"""Capsule and hull distances against brute-force sampling; the robot's capsules enclose its collision
shapes, sit where the twin puts the links, and move with the velocities of finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from common.layout import PICKING_V1
from services.safety.geometry import ConvexHull, capsule_pairs, closest_segment_points, point_segment_distance
from services.safety.robot import RobotGeometry
from twin.robots import robot_spec

GRID = np.linspace(0.0, 1.0, 401)


def brute_segment_distance(p0, p1, q0, q1) -> float:
    """The smallest distance between 401 x 401 points spread along the two segments."""
    p = p0 + GRID[:, None] * (p1 - p0)
    q = q0 + GRID[:, None] * (q1 - q0)
    return float(np.min(np.linalg.norm(p[:, None, :] - q[None, :, :], axis=2)))


def random_segments(rng: np.random.Generator, n: int):
    """Segments of every kind: general, parallel, collinear, crossing, and of zero length."""
    cases = []
    for k in range(n):
        p0, p1, q0, q1 = rng.normal(size=(4, 3))
        kind = k % 6
        if kind == 1:  # parallel
            q1 = q0 + (p1 - p0) * rng.uniform(-2, 2)
        elif kind == 2:  # collinear, overlapping or not
            q0, q1 = p0 + (p1 - p0) * rng.uniform(-1, 2), p0 + (p1 - p0) * rng.uniform(-1, 2)
        elif kind == 3:  # the first a point
            p1 = p0.copy()
        elif kind == 4:  # both points
            p1, q1 = p0.copy(), q0.copy()
        elif kind == 5:  # crossing: they meet at a point inside both
            m = p0 + 0.3 * (p1 - p0)
            q1 = m + (m - q0) * rng.uniform(0.2, 1.5)
        cases.append((p0, p1, q0, q1))
    return cases


def test_segment_distances_match_brute_force_sampling_in_every_configuration():
    rng = np.random.default_rng(1)
    for p0, p1, q0, q1 in random_segments(rng, 120):
        got = closest_segment_points(p0, p1, q0, q1)
        brute = brute_segment_distance(p0, p1, q0, q1)
        spacing = (np.linalg.norm(p1 - p0) + np.linalg.norm(q1 - q0)) / 400
        # Never above what sampling finds, and at most the sampling's resolution below it.
        assert float(got.distance_m) <= brute + 1e-9
        assert float(got.distance_m) >= brute - spacing - 1e-9
        # The points returned lie on the segments at the parameters returned and are that far apart.
        assert 0 <= got.s <= 1 and 0 <= got.t <= 1
        np.testing.assert_allclose(got.p, p0 + got.s * (p1 - p0), atol=1e-12)
        np.testing.assert_allclose(got.q, q0 + got.t * (q1 - q0), atol=1e-12)
        assert np.isclose(np.linalg.norm(got.p - got.q), got.distance_m)


def test_capsule_pairs_give_surface_distances_and_points_on_both_surfaces():
    rng = np.random.default_rng(2)
    a1, b1 = rng.normal(size=(2, 5, 3))
    a2, b2 = rng.normal(size=(2, 7, 3)) + np.array([1.5, 0, 0])
    r1 = rng.uniform(0.0, 0.2, 5)
    r2 = rng.uniform(0.0, 0.2, 7)
    pairs = capsule_pairs(a1, b1, r1, a2, b2, r2)
    assert pairs.distance_m.shape == (5, 7)
    for i in range(5):
        for j in range(7):
            axis = brute_segment_distance(a1[i], b1[i], a2[j], b2[j])
            assert pairs.distance_m[i, j] == pytest.approx(axis - r1[i] - r2[j], abs=0.02)
            p, q = pairs.first_point_m[i, j], pairs.second_point_m[i, j]
            # Each point is on its capsule's surface; apart by the distance when the capsules do not touch.
            assert point_segment_distance(p[None], a1[i], b1[i])[0] == pytest.approx(r1[i], abs=1e-9)
            assert point_segment_distance(q[None], a2[j], b2[j])[0] == pytest.approx(r2[j], abs=1e-9)
            if pairs.distance_m[i, j] > 0:
                assert np.linalg.norm(q - p) == pytest.approx(pairs.distance_m[i, j], abs=1e-9)
            assert np.linalg.norm(pairs.direction[i, j]) == pytest.approx(1.0)


def test_overlapping_capsules_have_a_negative_distance():
    pairs = capsule_pairs([[0, 0, 0]], [[1, 0, 0]], [0.1], [[0.5, 0.15, -1]], [[0.5, 0.15, 1]], [0.1])
    assert pairs.distance_m[0, 0] == pytest.approx(0.15 - 0.2)


def _box_point_distance(points: np.ndarray, half: np.ndarray) -> np.ndarray:
    outside = np.maximum(np.abs(points) - half, 0.0)
    return np.linalg.norm(outside, axis=1)


def test_convex_hull_distance_matches_sampling_of_the_capsule_axis():
    half = np.array([0.1, 0.05, 0.2])
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * half
    hull = ConvexHull(corners)
    rng = np.random.default_rng(3)
    angle = 0.4
    rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    pos = np.array([0.3, -0.2, 0.5])
    for _ in range(20):
        a, b = pos + rng.normal(scale=0.6, size=(2, 3))
        radius = 0.03
        samples = a + GRID[:, None] * (b - a)
        local = (samples - pos) @ rot  # into the box's frame
        brute = float(np.min(_box_point_distance(local, half))) - radius
        d, p_capsule, p_hull = hull.capsule_distance(rot, pos, a, b, radius)
        if brute > 0.01:  # coal's nearest points are exact when apart
            assert d == pytest.approx(brute, abs=2e-3)
            assert np.linalg.norm(p_capsule - p_hull) == pytest.approx(d, abs=1e-6)
        else:
            assert d <= 0.01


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
