"""The path check's quick test: the arm's bounding capsules (``ArmBounds``) sit where pinocchio puts the
bodies, never clear a configuration the exact test refuses, and the path check answers the same with them
as without."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import proto
from proto import Header, PlanFailure
from services.planner.collision import CollisionScene, Obstacle, densify, densify_segments, shape_capsules
from services.planner.config import Config
from services.planner.core import Planner

MARGIN_M, CLEARANCE_M = 0.01, 0.03


@pytest.fixture(scope="module", params=("baxter", "yumi"))
def planner(request) -> Planner:
    return Planner(Config(robot=request.param))


def _random_shape(rng, name: str, near_m: np.ndarray, spread_m: float) -> proto.Shape:
    """A sphere, capsule or box (a worker's limb or a tool) within ``spread_m`` of a point (along each
    axis), in the world."""
    kind = rng.choice([proto.ShapeKind.SPHERE, proto.ShapeKind.CAPSULE, proto.ShapeKind.BOX])
    centre = tuple(float(v) for v in near_m + rng.uniform(-spread_m, spread_m, 3))
    quat = rng.normal(size=4)
    size = {proto.ShapeKind.SPHERE: (rng.uniform(0.02, 0.08), 0.0, 0.0),
            proto.ShapeKind.CAPSULE: (rng.uniform(0.02, 0.06), rng.uniform(0.02, 0.15), 0.0),
            proto.ShapeKind.BOX: tuple(rng.uniform(0.01, 0.1, 3))}[kind]  # fmt: skip
    return proto.Shape(name=name, group="worker", kind=kind, size_m=tuple(float(v) for v in size),
                       pose=proto.Pose(position_m=centre, orientation_xyzw=tuple(float(v) for v in quat / np.linalg.norm(quat))))  # fmt: skip


def _near_the_arm(p: Planner, arm: str, q: np.ndarray, rng, n: int, spread_m: float = 0.3) -> list[proto.Shape]:
    """``n`` shapes, each near one of the arm's bodies at ``q`` picked at random."""
    ends, _ = p._bounds[arm].capsules(q[None])
    base = p.kin.arm(arm).base_in_world
    mids = [base.act(m) for m in ends[0].mean(axis=1)]
    return [_random_shape(rng, f"s{i}", mids[rng.integers(len(mids))], spread_m) for i in range(n)]


def test_the_bounds_place_the_joints_where_pinocchio_does(planner):
    p = planner
    rng = np.random.default_rng(1)
    data = p.geometry.model.createData()
    for arm in p.kin.arms:
        kin = p.kin.arm(arm)
        path = np.array([kin.random_configuration(rng) for _ in range(20)])
        rot, pos = p._bounds[arm].joint_frames(path)
        joints = [p.geometry.model.getJointId(n) for n in kin.joint_names]
        for c, q in enumerate(path):
            pin.forwardKinematics(p.geometry.model, data, p.geometry.q_full({arm: q}))
            for k, j in enumerate(joints):
                assert np.allclose(rot[c, k], data.oMi[j].rotation, atol=1e-9)
                assert np.allclose(pos[c, k], data.oMi[j].translation, atol=1e-9)


def test_a_configuration_the_bounds_clear_keeps_the_margin_and_most_are_cleared(planner):
    """Random configurations with random shapes near the arm: wherever the exact test finds a body within
    the margin and clearance of a shape the bounds say near (and name that shape); and the bounds clear a
    good share of the configurations the exact test finds clear (a bound that clears nothing is no use)."""
    p = planner
    rng = np.random.default_rng(2)
    refused = cleared = clear = 0
    for trial in range(120):
        arm = ("left", "right")[trial % 2]
        kin = p.kin.arm(arm)
        q = kin.random_configuration(rng)
        shapes = _near_the_arm(p, arm, q, rng, 3)
        scene = CollisionScene(p.geometry, arm, p.kin.arm("left" if arm == "right" else "right").home_rad,
                               [Obstacle.from_shape(s, CLEARANCE_M) for s in shapes], margin_m=MARGIN_M,
                               robot_pairs=False)  # fmt: skip
        near, met = p._bounds[arm].near(q[None], shape_capsules(shapes, kin.world_in_base), MARGIN_M + CLEARANCE_M)
        if scene.valid(q):
            clear += 1
            cleared += not near[0]
        else:
            refused += 1
            assert near[0], f"trial {trial}: the bounds cleared a configuration within the margin"
            hit = {b.split("obstacle:")[1] for _, b in scene.collisions(q)}
            assert hit <= {s.name for s, m in zip(shapes, met) if m}, "the shapes in contact are among those met"
    assert refused > 10 and clear > 10, (refused, clear)
    assert cleared > 0.3 * clear, f"the bounds cleared {cleared} of {clear} clear configurations"


def test_the_path_check_answers_the_same_with_the_bounds_as_without(planner):
    p = planner
    rng = np.random.default_rng(3)
    blocked = 0
    for trial in range(40):
        arm = ("left", "right")[trial % 2]
        kin = p.kin.arm(arm)
        a, b = kin.random_configuration(rng), kin.random_configuration(rng)
        path = a + np.linspace(0.0, 1.0, 12)[:, None] * (b - a)
        shapes = _near_the_arm(p, arm, path[6], rng, 2, spread_m=0.5)
        req = proto.PathCheckRequest(header=Header(), arm=arm, path_rad=path.tolist(), obstacles=shapes,
                                     obstacle_clearance_m=CLEARANCE_M)  # fmt: skip
        quick, exact = p.check(req), p.check(req, bounds=False)
        assert quick.success and exact.success
        assert (quick.clear, quick.blocked_index) == (exact.clear, exact.blocked_index), f"trial {trial}"
        assert quick.contacts == exact.contacts
        blocked += not quick.clear
    assert 5 < blocked < 35, f"{blocked} of 40 paths blocked: the trials should go both ways"


def test_shape_capsules_follow_the_pose_and_a_bad_shape_is_refused_by_name(baxter_planner):
    p = baxter_planner
    kin = p.kin.arm("left")
    half_turn_z = (0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4))  # x axis onto y
    capsule = proto.Shape(name="forearm", group="worker", kind=proto.ShapeKind.CAPSULE, size_m=(0.05, 0.2, 0.0),
                          pose=proto.Pose(position_m=(1.0, 0.5, 1.0), orientation_xyzw=half_turn_z))  # fmt: skip
    box = proto.Shape(name="tray", group="bench", kind=proto.ShapeKind.BOX, size_m=(0.3, 0.4, 0.0 + 1.2),
                      pose=proto.Pose(position_m=(0.0, 0.0, 0.0)))  # fmt: skip
    a, b, r = shape_capsules([capsule, box], pin.SE3.Identity())
    assert np.allclose(a[0], [1.0, 0.3, 1.0]) and np.allclose(b[0], [1.0, 0.7, 1.0]) and r[0] == pytest.approx(0.05)
    assert np.allclose(a[1], 0.0) and np.allclose(b[1], 0.0) and r[1] == pytest.approx(1.3)
    a, _, _ = shape_capsules([capsule], kin.world_in_base)
    assert np.allclose(kin.base_in_world.act(a[0]), [1.0, 0.3, 1.0])
    segment = proto.Shape(name="cable", group="worker", kind=proto.ShapeKind.SEGMENT, size_m=(0.01, 0.0, 0.0),
                          pose=proto.Pose(position_m=(1.0, 0.5, 1.0)), end_m=(1.0, 0.6, 1.0))  # fmt: skip
    flat = proto.Shape(name="flat", group="worker", kind=proto.ShapeKind.CAPSULE, size_m=(0.0, 0.1, 0.0),
                       pose=proto.Pose(position_m=(1.0, 0.5, 1.0)))  # fmt: skip
    for bad in (segment, flat):
        assert shape_capsules([capsule, bad], pin.SE3.Identity()) is None
        reply = p.check(proto.PathCheckRequest(header=Header(), arm="left", path_rad=[kin.home_rad.tolist()],
                                               obstacles=[capsule, bad]))  # fmt: skip
        assert not reply.success and reply.failure is PlanFailure.INVALID_REQUEST and repr(bad.name) in reply.reason


@pytest.fixture(scope="module")
def baxter_planner() -> Planner:
    return Planner(Config(robot="baxter"))


def test_densify_segments_keeps_the_points_and_says_which_segment_each_configuration_is_on():
    path = np.zeros((3, 7))
    path[1, 0], path[2, 0] = 0.05, 0.06  # 0.05 rad at 0.02: 3 steps; then 0.01: 1 step
    configurations, segment = densify_segments(path, 0.02)
    assert np.allclose(configurations[:, 0], [0.0, 0.05 / 3, 0.1 / 3, 0.05, 0.06])
    assert segment.tolist() == [0, 0, 0, 0, 1]
    assert np.allclose(densify(path, 0.02), configurations)
    one, at = densify_segments(path[:1], 0.02)
    assert one.shape == (1, 7) and at.tolist() == [0]
