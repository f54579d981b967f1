"""Collision checking, motion planning and the planner's answers: planned motions are free of collisions
when densely re-checked, respect the joint limits, reach their targets along straight approach lines, keep
clear of the other arm's planned motion, and every failure is an answer with a reason."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import proto
from proto import Header, IkMode, PlanFailure, PlanKind, PlanRequest
from proto.planning import DOWN_XYZW
from services.planner import ompl_plan
from services.planner.collision import CollisionScene, Obstacle, densify
from services.planner.config import Config
from services.planner.core import Planner

ROBOTS = ("baxter", "yumi")
TABLE_Z = 0.75


@pytest.fixture(scope="module", params=ROBOTS)
def planner(request) -> Planner:
    return Planner(Config(robot=request.param))


@pytest.fixture(scope="module")
def baxter() -> Planner:
    return Planner(Config(robot="baxter"))


def _box(name: str, centre, half) -> proto.Shape:
    return proto.Shape(name=name, group="bench", kind=proto.ShapeKind.BOX, size_m=tuple(half),
                       pose=proto.Pose(position_m=tuple(centre)))  # fmt: skip


def _homes(p: Planner, arm: str) -> dict:
    other = "right" if arm == "left" else "left"
    return {"start_rad": p.kin.arm(arm).home_rad.tolist(), "other_arm_rad": p.kin.arm(other).home_rad.tolist()}


def _positions(reply: proto.PlanReply) -> np.ndarray:
    return np.array([pt.position_rad for seg in reply.segments for pt in seg.trajectory.points])


def _pose(position) -> "Pose":
    from services.planner.kinematics import Pose

    return Pose(np.asarray(position, float), np.eye(3))


def _obstacle_distance(scene: CollisionScene, q: np.ndarray) -> tuple[float, str]:
    """The smallest distance from the arm at ``q`` to the scene's obstacles, m, and the link."""
    scene.q[scene.index] = q
    pin.computeDistances(scene.model, scene.data, scene.geom, scene.gdata, scene.q)
    best = (np.inf, "")
    for pair, r in zip(scene.geom.collisionPairs, scene.gdata.distanceResults, strict=True):
        if scene.geom.geometryObjects[pair.second].name.startswith("obstacle:") and r.min_distance < best[0]:
            best = (float(r.min_distance), scene.geom.geometryObjects[pair.first].name)
    return best


def _pick_target(p: Planner, arm: str) -> tuple[float, float, float]:
    """A point in the arm's areas, an apple's centre above the bench."""
    area = p.kin.layout.area(p.kin.layout.arm_areas[arm][0])
    x, y = area.centre_xy
    return (x, y, TABLE_Z + 0.035)


# --------------------------------------------------------------------------------------------------
# Collision checking


def test_self_collision_pairs_come_from_the_srdf_or_from_sampling(planner):
    g = planner.geometry
    assert g.pairs_source.startswith("srdf" if planner.kin.spec.uid == "baxter" else "sampled")
    n = len(g.link_of)
    assert not np.any(np.diag(g.pair_checked)) and np.array_equal(g.pair_checked, g.pair_checked.T)
    for a in range(n):
        for b in range(n):
            if g.geom.geometryObjects[a].parentJoint == g.geom.geometryObjects[b].parentJoint:
                assert not g.pair_checked[a, b]  # one rigid body
    # The two arms are checked against each other.
    left, right = g.arm_objects["left"], g.arm_objects["right"]
    assert g.pair_checked[np.ix_(left, right)].sum() > len(left)
    for arm in ("left", "right"):
        scene = CollisionScene(g, arm, planner.kin.arm("right" if arm == "left" else "left").home_rad, [planner.bench])
        assert scene.valid(planner.kin.arm(arm).home_rad), scene.collisions(planner.kin.arm(arm).home_rad)


def test_the_broad_phase_agrees_with_every_pair_checked_one_by_one(planner):
    arm = planner.kin.arm("left")
    scene = CollisionScene(planner.geometry, "left", planner.kin.arm("right").home_rad,
                           [planner.bench], margin_m=0.01)  # fmt: skip
    rng = np.random.default_rng(0)
    free = hits = 0
    for _ in range(300):
        q = arm.random_configuration(rng)
        valid = scene.valid(q)
        assert valid == (not scene.collisions(q))
        free += valid
        hits += not valid
    assert free > 30 and hits > 30


def test_a_link_in_the_bench_is_named_and_the_margin_counts():
    p = Planner(Config(robot="baxter"))
    arm = p.kin.arm("left")
    res = p.solve_ik("left", (0.2, 0.0, TABLE_Z - 0.02), check_collisions=False, mode=IkMode.POSITION_APPROACH)
    assert res.success
    scene = CollisionScene(p.geometry, "left", p.kin.arm("right").home_rad, [p.bench], margin_m=0.01)
    below = np.array(res.position_rad)
    assert not scene.valid(below) and any(b == "obstacle:bench" for _, b in scene.collisions(below))
    assert scene.min_distance(below)[0] < 0
    # The gripper point 12 mm above the bench top (its fingertips reach 5 mm below it): in contact with
    # nothing, but inside the 1 cm margin.
    near = np.array(p.solve_ik("left", (0.2, 0.0, TABLE_Z + 0.012), check_collisions=False,
                               mode=IkMode.POSITION_APPROACH).position_rad)  # fmt: skip
    lowest = min(scene.min_distance(near)[0], 1.0)
    assert 0.0 < lowest < 0.01
    assert not scene.valid(near) and scene.valid(near, exact=True)
    scene.relax_near([near], 0.1)
    assert scene.valid(near)
    assert arm.within_limits(near)


# --------------------------------------------------------------------------------------------------
# Planning


def _blocking_box(p: Planner, arm: str) -> proto.Shape:
    """A box around the gripper halfway along the straight joint motion from home to the pre-grasp of the
    pick target: the direct motion runs into it."""
    target = np.array(_pick_target(p, arm)) + [0.0, 0.0, 0.10]
    pre = p.solve_ik(arm, target, mode=IkMode.POSITION_APPROACH, seed_rad=p.kin.arm(arm).home_rad.tolist())
    assert pre.success, pre.reason
    mid = p.end_effector(arm, (p.kin.arm(arm).home_rad + np.array(pre.position_rad)) / 2).position_m
    return _box("block", mid, (0.04, 0.04, 0.04))


def test_a_pick_around_an_obstacle_is_collision_free_when_densely_rechecked(planner):
    p = planner
    arm = "left"
    wall = _blocking_box(p, arm)
    target = _pick_target(p, arm)
    reply = p.plan_pick(arm, target, obstacles=[wall], time_budget_s=5.0, **_homes(p, arm))
    assert reply.success, reply.reason
    assert [s.name for s in reply.segments] == ["move", "descend", "retreat"]
    scene = CollisionScene(p.geometry, arm, p.kin.arm("right").home_rad, [p.bench, Obstacle.from_shape(wall)],
                           margin_m=p.config.collision_margin_m)  # fmt: skip
    # Without the search, the straight motion to the pre-grasp runs into the wall: the obstacle mattered.
    move = np.array([pt.position_rad for pt in reply.segments[0].trajectory.points])
    assert scene.first_invalid(np.vstack([move[0], move[-1]]), 0.005, exact=True) is not None
    # Every motion touches nothing, checked at 2 mrad.
    for seg in reply.segments:
        path = np.array([pt.position_rad for pt in seg.trajectory.points])
        dense = densify(path, 0.002)
        assert all(scene.valid(q, exact=True) for q in dense), seg.name
    # Away from its ends the move keeps the margin, less the 5 mm that a grazing motion may lose between the
    # planner's checks (as in the clearance test below).
    start, goal = move[0], move[-1]
    far = [q for q in densify(move, 0.005)
           if min(np.linalg.norm(q - start), np.linalg.norm(q - goal)) > p.config.relax_radius_rad]  # fmt: skip
    kept = CollisionScene(p.geometry, arm, p.kin.arm("right").home_rad, [p.bench, Obstacle.from_shape(wall)],
                          margin_m=p.config.collision_margin_m - 0.005)  # fmt: skip
    assert far and all(kept.valid(q) for q in far)


def test_a_clearance_from_the_requests_obstacles_keeps_the_motion_that_far_from_them(baxter):
    """A person is kept farther from than a bench: with ``obstacle_clearance_m`` the planned move keeps
    it (beyond the margin) from the request's obstacles, relaxed only near its start and goal."""
    p, arm = baxter, "left"
    mid = _blocking_box(p, arm).pose.position_m
    ball = proto.Shape(name="worker", group="worker", kind=proto.ShapeKind.SPHERE, size_m=(0.05, 0.0, 0.0),
                       pose=proto.Pose(position_m=mid))  # fmt: skip
    clear = 0.10
    target = _pick_target(p, arm)
    reply = p.plan_pick(arm, target, obstacles=[ball], obstacle_clearance_m=clear, time_budget_s=5.0,
                        **_homes(p, arm))  # fmt: skip
    assert reply.success, reply.reason
    move = np.array([pt.position_rad for pt in reply.segments[0].trajectory.points])
    # The planner checks the move every ``recheck_resolution_rad`` (5 mrad), at other configurations than
    # this test's; between two of its checks a shortcut that grazes the clearance may come closer by at most
    # what a link moves in half a step (2.5 mrad, at a lever of up to about 2 m summed over the joints: 5 mm).
    slack = 0.005
    scene = CollisionScene(p.geometry, arm, p.kin.arm("right").home_rad,
                           [Obstacle.from_shape(ball, clear - slack)], margin_m=p.config.collision_margin_m)  # fmt: skip

    def far_from_ends(move):
        return [q for q in densify(move, 0.005)
                if min(np.linalg.norm(q - move[0]), np.linalg.norm(q - move[-1])) > p.config.relax_radius_rad]  # fmt: skip

    kept = far_from_ends(move)
    assert kept and all(scene.valid(q) for q in kept), "the move keeps the clearance"
    # The clearance mattered: the direct motion between the same ends passes closer. (Not the move planned
    # without the clearance: a sampled path may keep it by chance.)
    direct = np.vstack([move[0], move[-1]])
    assert not all(scene.valid(q) for q in far_from_ends(direct)), "the direct motion passes closer"


def test_a_motion_may_end_within_an_obstacles_clearance_but_not_within_the_margin(baxter):
    p, arm = baxter, "left"
    q = p.kin.arm(arm).home_rad
    tip = p.end_effector(arm, q).position_m
    # A ball under the gripper at home, its gap to the fingers: beyond a 10 cm clearance, inside it, inside
    # the 1 cm margin.
    scene0 = CollisionScene(p.geometry, arm, p.kin.arm("right").home_rad, [], margin_m=0.01)
    verdicts = {}
    for gap, (lo, hi) in {0.30: (0.2, 0.4), 0.06: (0.04, 0.08), 0.005: (0.0, 0.01)}.items():
        ball = Obstacle("hand", proto.ShapeKind.SPHERE, (0.04, 0, 0), _pose(tip - [0, 0, 0.04 + gap]), 0.10)
        scene = CollisionScene(p.geometry, arm, p.kin.arm("right").home_rad, [ball], margin_m=0.01)
        assert lo < _obstacle_distance(scene, q)[0] < hi
        verdicts[gap] = (scene.valid(q), scene.valid_goal(q))
    assert scene0.valid(q) and scene0.valid_goal(q)
    assert verdicts == {0.30: (True, True), 0.06: (False, True), 0.005: (False, False)}


def test_a_path_check_sees_only_the_obstacles_and_where_the_path_first_meets_them(baxter):
    """The ``check`` query: a descent to a grasp beside the bench (closer to it than the margin) is clear
    without obstacles, as is the arm against the other arm; a ball under the grasp blocks the path in the
    segment that reaches it, within the margin plus the clearance asked for, not beyond."""
    p, arm = baxter, "right"
    target = np.array(_pick_target(p, arm))
    reply = p.plan_pick(arm, target, **_homes(p, arm))
    assert reply.success, reply.reason
    descend = [pt.position_rad for pt in reply.segments[1].trajectory.points]
    tips = [p.end_effector(arm, q).position_m for q in descend]

    def check(obstacles, clearance=0.0, path=descend):
        return p.check(proto.PathCheckRequest(header=Header(), arm=arm, path_rad=path, obstacles=obstacles,
                                              obstacle_clearance_m=clearance))  # fmt: skip

    free = check([])
    assert free.success and free.clear and free.blocked_index == -1 and free.collision_checks == 0
    # A ball 8 cm below the grasp point, 5 cm from the fingers there: the path's last stretch comes within
    # the margin (1 cm) and a 5 cm clearance of it.
    ball = proto.Shape(name="hand_left", group="worker", kind=proto.ShapeKind.SPHERE, size_m=(0.03, 0, 0),
                       pose=proto.Pose(position_m=tuple(target - [0, 0, 0.08])))  # fmt: skip
    near = check([ball], 0.05)
    assert near.success and not near.clear and any("obstacle:hand_left" in c for c in near.contacts)
    gap_first = _tip_gap(p, arm, descend[near.blocked_index], ball)
    assert 0 <= near.blocked_index < len(descend) - 1 and gap_first > 0.06 - 1e-3, "blocked within the segment after it"
    assert _tip_gap(p, arm, descend[near.blocked_index + 1], ball) <= 0.06 + 1e-3
    assert check([ball], 0.0).clear, "without the clearance it keeps the margin"
    assert np.linalg.norm(tips[-1] - target) < 1e-3
    bad = check([ball], -0.1)
    assert not bad.success and bad.failure is PlanFailure.INVALID_REQUEST and "obstacle_clearance_m" in bad.reason
    assert not check([], path=[]).success


def _tip_gap(p: Planner, arm: str, q, ball: proto.Shape) -> float:
    """The distance from the arm's links to a ball at ``q``, m."""
    ob = Obstacle.from_shape(ball)
    scene = CollisionScene(p.geometry, arm, p.kin.arm("left").home_rad, [ob], margin_m=0.0, robot_pairs=False)
    return scene.min_distance(np.asarray(q))[0]


def test_the_descent_is_a_straight_top_down_line_to_the_target(planner):
    p = planner
    arm = "right"
    target = np.array(_pick_target(p, arm))
    reply = p.plan_pick(arm, target, **_homes(p, arm))
    assert reply.success, reply.reason
    descend = np.array([pt.position_rad for pt in reply.segments[1].trajectory.points])
    tips = np.array([p.end_effector(arm, q).position_m for q in descend])
    assert np.allclose(reply.segments[1].trajectory.tool_path_m, tips, atol=1e-9), "the tool path, for viewers"
    assert np.linalg.norm(tips[-1] - target) < 1e-3
    assert np.linalg.norm(tips[0] - (target + [0, 0, 0.10])) < 1e-3
    assert np.max(np.linalg.norm(tips[:, :2] - target[:2], axis=1)) < p.config.cartesian_tolerance_m + 1e-4
    assert np.all(np.diff(tips[:, 2]) <= 1e-6)  # always down
    down = p.end_effector(arm, descend[-1]).rotation[:, 2]
    assert np.arccos(np.clip(down @ [0, 0, -1], -1, 1)) < 0.01
    retreat = np.array([pt.position_rad for pt in reply.segments[2].trajectory.points])
    assert np.allclose(retreat[0], descend[-1]) and np.allclose(retreat[-1], descend[0])
    assert np.allclose(reply.goal_rad, descend[0])


def test_trajectories_respect_the_limits_and_start_and_end_at_rest_where_they_should(planner):
    p = planner
    for arm in ("left", "right"):
        a = p.kin.arm(arm)
        homes = _homes(p, arm)
        for scale in (1.0, 0.5):
            reply = p.plan_pick(arm, _pick_target(p, arm), speed_scale=scale, **homes)
            assert reply.success, reply.reason
            previous_end = np.array(homes["start_rad"])
            total = length = 0.0
            for seg in reply.segments:
                traj = seg.trajectory
                assert traj.joint_names == list(a.joint_names) and traj.arm == arm
                q = np.array([pt.position_rad for pt in traj.points])
                v = np.array([pt.velocity_rad_s for pt in traj.points])
                acc = np.array([pt.acceleration_rad_s2 for pt in traj.points])
                assert np.all(np.abs(v) <= a.max_velocity_rad_s * scale + 1e-9)
                assert np.all(np.abs(acc) <= a.max_acceleration_rad_s2 * scale**2 + 1e-9)
                assert np.any(np.isclose(np.abs(acc), a.max_acceleration_rad_s2 * scale**2))  # not needlessly slow
                assert np.allclose(v[0], 0) and np.allclose(v[-1], 0)
                assert np.allclose(q[0], previous_end, atol=1e-9)
                assert np.all(q >= a.lower_rad - 1e-9) and np.all(q <= a.upper_rad + 1e-9)
                previous_end = q[-1]
                total += traj.duration_s
                length += ompl_plan.path_length(q)
            assert np.allclose(previous_end, reply.goal_rad)
            assert reply.duration_s == pytest.approx(total)
            assert reply.path_length_rad == pytest.approx(length, rel=1e-3)


def test_a_clear_motion_needs_no_search_and_a_blocked_one_is_searched_and_shortcut(baxter):
    p = baxter
    arm = p.kin.arm("left")
    target = np.array(_pick_target(p, "left")) + [0.0, 0.0, 0.10]
    goal = np.array(p.solve_ik("left", target, mode=IkMode.POSITION_APPROACH, seed_rad=arm.home_rad.tolist()).position_rad)
    clear = CollisionScene(p.geometry, "left", p.kin.arm("right").home_rad, [p.bench])
    direct = ompl_plan.plan_path(clear, arm.home_rad, goal, arm.lower_rad, arm.upper_rad)
    assert direct.success and direct.direct and direct.searches == 0 and len(direct.path) == 2
    blocked = CollisionScene(p.geometry, "left", p.kin.arm("right").home_rad,
                             [p.bench, Obstacle.from_shape(_blocking_box(p, "left"))])  # fmt: skip
    found = ompl_plan.plan_path(blocked, arm.home_rad, goal, arm.lower_rad, arm.upper_rad, time_budget_s=5.0)
    assert found.success and not found.direct and found.searches >= 1 and found.checks > 0
    assert np.allclose(found.path[0], arm.home_rad) and np.allclose(found.path[-1], goal)
    assert 3 <= len(found.path) <= 6  # a few corners around the box, after shortcutting
    assert ompl_plan.path_length(found.path) > ompl_plan.path_length(direct.path)
    assert blocked.first_invalid(found.path, 0.002) is None


def test_planners_are_chosen_by_name(baxter):
    assert ompl_plan.planner_name("RRT*") == "rrtstar" and ompl_plan.planner_name("BIT*") == "bitstar"
    assert ompl_plan.planner_name("") == ompl_plan.DEFAULT_PLANNER
    assert {"rrtconnect", "rrtstar", "prm", "bitstar"} <= set(ompl_plan.available())
    wall = _blocking_box(baxter, "left")
    for name in ("PRM", "KPIECE"):
        reply = baxter.plan_pick("left", _pick_target(baxter, "left"), obstacles=[wall], planner=name,
                                 time_budget_s=2.0, **_homes(baxter, "left"))  # fmt: skip
        assert reply.success and reply.planner == ompl_plan.planner_name(name), reply.reason


def test_a_line_moves_the_gripper_straight_by_the_offset(baxter):
    start = np.array(baxter.plan_pick("left", _pick_target(baxter, "left"), **_homes(baxter, "left")).goal_rad)
    begin = baxter.end_effector("left", start)
    reply = baxter.plan(PlanRequest(header=Header(), arm="left", kind=PlanKind.LINE, line_offset_m=(0.0, 0.05, 0.04),
                                    start_rad=start.tolist(), other_arm_rad=baxter.kin.arm("right").home_rad.tolist()))
    assert reply.success, reply.reason
    end = baxter.end_effector("left", reply.goal_rad)
    assert np.linalg.norm(end.position_m - (begin.position_m + [0.0, 0.05, 0.04])) < 1e-3
    assert np.linalg.norm(pin.log3(begin.rotation.T @ end.rotation)) < 0.01


def test_the_other_arms_planned_motion_is_avoided():
    """The right arm, planned with the left arm's pick swept: none of its configurations meets any
    configuration the left arm passes through. Held at home instead, the left arm would be in the way."""
    p = Planner(Config(robot="baxter"))
    left, right = p.kin.arm("left"), p.kin.arm("right")
    lp = p.plan_pick("left", (-0.08, 0.0, 0.80), **_homes(p, "left"))
    assert lp.success, lp.reason
    left_path = _positions(lp)

    def conflicts(reply) -> int:
        ours = _positions(reply)[::3]
        n = 0
        for c in densify(left_path[::5], 0.05)[::3]:
            scene = CollisionScene(p.geometry, "right", c, [], margin_m=0.0)
            n += sum(not scene.valid(q, exact=True) for q in ours)
        return n

    blind = p.plan_pick("right", (-0.16, 0.0, 0.80), **_homes(p, "right"))
    assert blind.success and conflicts(blind) > 0
    swept = p.plan_pick("right", (-0.16, 0.0, 0.80), other_arm_path_rad=left_path[::10].tolist(), **_homes(p, "right"))
    assert not swept.success and swept.failure is PlanFailure.GOAL_IN_COLLISION
    beside = p.plan_pick("right", (-0.22, 0.0, 0.80), other_arm_path_rad=left_path[::10].tolist(), **_homes(p, "right"))
    assert beside.success, beside.reason
    assert conflicts(beside) == 0
    assert right.within_limits(np.array(beside.goal_rad)) and left.within_limits(left_path[-1])


# --------------------------------------------------------------------------------------------------
# Failures are answers


def test_failures_are_answers_with_a_kind_and_a_reason(baxter):
    p = baxter
    homes = _homes(p, "left")
    unreachable = p.plan_pick("left", (0.0, -1.5, 0.8), **homes)
    assert not unreachable.success and unreachable.failure is PlanFailure.UNREACHABLE and "pre-grasp" in unreachable.reason
    inside = p.solve_ik("left", (0.2, 0.0, TABLE_Z - 0.05), check_collisions=False, mode=IkMode.POSITION_APPROACH)
    assert inside.success
    start_bad = p.plan_home("left", start_rad=inside.position_rad, other_arm_rad=homes["other_arm_rad"])
    assert start_bad.failure is PlanFailure.START_IN_COLLISION and "obstacle:bench" in start_bad.reason
    goal_bad = p.plan_joint("left", inside.position_rad, **homes)
    assert goal_bad.failure is PlanFailure.GOAL_IN_COLLISION and "obstacle:bench" in goal_bad.reason
    box = _box("crate", (0.3, 0.0, TABLE_Z + 0.1), (0.08, 0.08, 0.1))
    pose_bad = p.plan(PlanRequest(header=Header(), arm="left", kind=PlanKind.POSE, obstacles=[box],
                                  target=proto.Pose(position_m=(0.3, 0.0, TABLE_Z + 0.1), orientation_xyzw=DOWN_XYZW),
                                  **homes))  # fmt: skip
    assert pose_bad.failure is PlanFailure.GOAL_IN_COLLISION and "refused" in pose_bad.reason
    lid = _box("lid", (0.3, 0.0, TABLE_Z + 0.035 + 0.05), (0.06, 0.06, 0.005))
    blocked = p.plan_pick("left", (0.3, 0.0, TABLE_Z + 0.035), obstacles=[lid], **homes)
    assert blocked.failure is PlanFailure.APPROACH_BLOCKED and "obstacle:lid" in blocked.reason
    hurried = p.plan_pick("left", _pick_target(p, "left"), obstacles=[_blocking_box(p, "left")], time_budget_s=1e-4,
                          **homes)  # fmt: skip
    assert hurried.failure is PlanFailure.NO_PATH and "within" in hurried.reason
    for reply in (unreachable, start_bad, goal_bad, pose_bad, blocked, hurried):
        assert reply.reason and not reply.segments and reply.planning_time_s > 0


@pytest.mark.parametrize(
    ("fields", "says"),
    [
        ({"arm": "middle"}, "no arm 'middle'"),
        ({"goal_rad": [0.0] * 6}, "7 joint values"),
        ({"goal_rad": [9.0] * 7}, "outside the joint limits"),
        ({"planner": "astar"}, "unknown planner"),
        ({"speed_scale": 0.0}, "speed_scale"),
        ({"time_budget_s": -1.0}, "time_budget_s"),
        ({"obstacle_clearance_m": -0.1}, "obstacle_clearance_m"),
        ({"header": Header(frame_id="camera")}, "frame"),
        ({"obstacles": [proto.Shape(name="s", group="g", kind=proto.ShapeKind.SEGMENT, size_m=(0.1, 0, 0),
                                    pose=proto.Pose())]}, "not an obstacle"),  # fmt: skip
        ({"start_rad": []}, "no joint state of the left arm"),
        ({"other_arm_rad": []}, "no joint state of the right arm"),
    ],
)
def test_requests_that_cannot_be_acted_on_get_an_invalid_request_answer(fields, says):
    p = Planner(Config(robot="baxter"))  # no joint state has arrived
    base = {"header": Header(frame_id="world"), "arm": "left", "kind": PlanKind.JOINT,
            "goal_rad": p.kin.arm("left").home_rad.tolist(), **_homes(p, "left")}  # fmt: skip
    if "header" in fields:
        base["kind"] = PlanKind.POSE
    reply = p.plan(PlanRequest(**{**base, **fields}))
    assert not reply.success and reply.failure is PlanFailure.INVALID_REQUEST
    assert says in reply.reason


def test_the_latest_joint_states_are_the_default_start(baxter):
    p = Planner(Config(robot="baxter"))
    left, right = p.kin.arm("left"), p.kin.arm("right")
    assert p.update_joint_state(proto.JointState(header=Header(), arm="left", names=list(left.joint_names),
                                                 position_rad=(left.home_rad + 0.1).tolist()))  # fmt: skip
    assert not p.update_joint_state(proto.JointState(header=Header(), arm="torso", names=["a"], position_rad=[0.0]))
    assert not p.update_joint_state(proto.JointState(header=Header(), arm="right", names=["x"], position_rad=[0.0]))
    assert p.latest("right") is None
    p.update_joint_state(proto.JointState(header=Header(), arm="right", names=list(right.joint_names)[::-1],
                                          position_rad=right.home_rad[::-1].tolist()))  # fmt: skip
    assert np.allclose(p.latest("right"), right.home_rad)
    reply = p.plan_home("left")
    assert reply.success, reply.reason
    assert np.allclose(reply.segments[0].trajectory.points[0].position_rad, left.home_rad + 0.1)
    assert np.allclose(reply.goal_rad, left.home_rad)


def test_ik_queries_answer_with_the_configuration_or_the_reason(baxter):
    p = baxter
    arm = p.kin.arm("left")
    world = p.solve_ik("left", (0.3, 0.05, 0.85), mode=IkMode.POSITION_APPROACH)
    assert world.success and world.failure is PlanFailure.NONE and not world.reason
    assert np.linalg.norm(p.end_effector("left", world.position_rad).position_m - [0.3, 0.05, 0.85]) <= 1e-3
    base_target = arm.fk(arm.home_rad + 0.2)
    in_base = p.ik(proto.IkRequest(header=Header(frame_id="base"), arm="left", check_collisions=False,
                                   target=proto.Pose(position_m=tuple(base_target.position_m),
                                                     orientation_xyzw=base_target.xyzw())))  # fmt: skip
    assert in_base.success
    assert np.linalg.norm(arm.fk(np.array(in_base.position_rad)).position_m - base_target.position_m) <= 1e-3
    crate = _box("crate", (0.3, 0.05, 0.85), (0.08, 0.08, 0.1))
    blocked = p.solve_ik("left", (0.3, 0.05, 0.85), mode=IkMode.POSITION_APPROACH, obstacles=[crate])
    assert blocked.failure is PlanFailure.GOAL_IN_COLLISION and "obstacle:crate" in blocked.reason
    far = p.solve_ik("left", (0.3, -2.0, 0.85))
    assert far.failure is PlanFailure.UNREACHABLE and far.position_error_m > 1.0 and far.attempts > 1
    bad = p.solve_ik("left", (0.3, 0.05, 0.85), orientation_xyzw=(0.0, 0.0, 0.0, 0.0))
    assert bad.failure is PlanFailure.INVALID_REQUEST and "quaternion" in bad.reason
