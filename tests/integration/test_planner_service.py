"""The planner service over real Zenoh: IK and plan queries answered from the arms' latest joint states,
malformed queries answered with an error while the service goes on; and a planned trajectory, executed by
the twin's simulated arm, puts the gripper on the target in the twin's world."""

from __future__ import annotations

import numpy as np

import proto
from common.bus import BusError
from proto import Header, IkMode, PlanFailure, PlanKind, PlanRequest, topics
from proto.planning import DOWN_XYZW
from services.planner import timing
from services.planner.kinematics import RobotKinematics

PLANNER = {"name": "planner", "module": "services.planner", "restart": {"policy": "never"},
           "inputs": {"joint_state": "*/joint_state"}, "config": {"robot": "baxter"}}  # fmt: skip


def _joint_state(kin: RobotKinematics, arm: str) -> proto.JointState:
    a = kin.arm(arm)
    return proto.JointState(header=Header(), arm=arm, names=list(a.joint_names), position_rad=a.home_rad.tolist())


def test_the_service_answers_ik_and_plan_queries_and_survives_malformed_ones(cell_file, supervise, cell_bus, wait_until):
    cf = cell_file([PLANNER])
    supervise(cf)
    bus = cell_bus(cf.cell, cf.endpoint, service="twin")
    assert wait_until(lambda: topics.alive_key(cf.cell, "planner") in bus.alive(topics.alive_pattern(cf.cell)), 60.0)
    kin = RobotKinematics.load("baxter")
    ik_key, plan_key = topics.key(cf.cell, "planner", topics.IK), topics.key(cf.cell, "planner", topics.PLAN)

    target = np.array([0.3, 0.05, 0.85])
    request = proto.IkRequest(header=Header(), arm="left", mode=IkMode.POSITION_APPROACH,
                              target=proto.Pose(position_m=tuple(target), orientation_xyzw=DOWN_XYZW))  # fmt: skip
    reply = bus.request(ik_key, request, proto.IkReply, timeout_s=10.0)
    assert reply.success, reply.reason
    reached = kin.arm("left").fk(np.array(reply.position_rad), world=True)
    assert np.linalg.norm(reached.position_m - target) <= 1e-3
    assert reply.joint_names == list(kin.arm("left").joint_names)

    # From the current state: the service keeps the arms' joint states it hears.
    publishers = {arm: bus.publisher(topics.JOINT_STATE, arm) for arm in ("left", "right")}
    pick = PlanRequest(header=Header(), arm="right", kind=PlanKind.PICK,
                       target=proto.Pose(position_m=(-0.3, 0.0, 0.8), orientation_xyzw=DOWN_XYZW))  # fmt: skip

    def planned():
        for arm, pub in publishers.items():
            pub.publish(_joint_state(kin, arm))
        answer = bus.request(plan_key, pick, proto.PlanReply, timeout_s=10.0)
        assert answer.success or answer.failure is PlanFailure.INVALID_REQUEST, answer.reason
        return answer if answer.success else None

    plan = wait_until(planned, 20.0, 0.2)
    assert plan, "no plan from the joint states"
    assert [s.name for s in plan.segments] == ["move", "descend", "retreat"]
    first = plan.segments[0].trajectory.points[0].position_rad
    assert np.allclose(first, kin.arm("right").home_rad)
    tip = kin.arm("right").fk(np.array(plan.segments[1].trajectory.points[-1].position_rad), world=True).position_m
    assert np.linalg.norm(tip - [-0.3, 0.0, 0.8]) <= 1e-3

    # Malformed: bytes that are no message, and another message type, get error replies...
    replies = list(bus.session.get(plan_key, payload=b"\x93not a message", timeout=5.0))
    assert replies and all(r.ok is None for r in replies)
    assert any("MessagePack" in r.err.payload.to_bytes().decode() or "valid" in r.err.payload.to_bytes().decode()
               for r in replies)  # fmt: skip
    try:
        bus.request(plan_key, proto.Clock(header=Header(), sim_time_ns=0, step=0, mode="realtime"), proto.PlanReply,
                    timeout_s=5.0)  # fmt: skip
        raise AssertionError("a Clock was answered as a plan request")
    except BusError as exc:
        assert "PlanRequest" in str(exc)
    # ... a request that decodes but cannot be acted on gets an answer with the reason ...
    odd = bus.request(plan_key, PlanRequest(header=Header(), arm="tail", kind=PlanKind.HOME), proto.PlanReply, timeout_s=5.0)
    assert not odd.success and odd.failure is PlanFailure.INVALID_REQUEST and "no arm 'tail'" in odd.reason
    # ... and the service still answers.
    home = bus.request(plan_key, PlanRequest(header=Header(), arm="left", kind=PlanKind.HOME,
                                             start_rad=list(reply.position_rad)), proto.PlanReply, timeout_s=10.0)  # fmt: skip
    assert home.success and np.allclose(home.goal_rad, kin.arm("left").home_rad)
    assert topics.alive_key(cf.cell, "planner") in bus.alive(topics.alive_pattern(cf.cell))


def test_a_planned_pick_executed_by_the_twin_puts_the_gripper_on_the_target_in_its_world():
    """Baxter's left arm in the twin (no worker), commanded at every physics step with the trajectory's
    position and velocity: it tracks the plan and ends where the IK put the gripper, in the twin's world."""
    from services.planner.config import Config as PlannerConfig
    from services.planner.core import Planner
    from services.twin.config import Config as TwinConfig
    from services.twin.core import TwinCore

    core = TwinCore(TwinConfig(render=False, worker=False, robot="baxter"))
    planner = Planner(PlannerConfig(robot="baxter"))
    root = core.cell.articulation.get_root_pose()
    assert np.allclose(root.p, planner.kin.base_in_world.translation, atol=1e-6)
    for side, hardware in core.arms.items():
        assert planner.update_joint_state(hardware.joint_state(Header()))

    # A target in the left arm's areas away from the scene's apples (they are not obstacles here).
    layout = planner.kin.layout
    apples = np.array([o.entity.pose.p for o in core.cell.objects.values()])
    candidates = [(x, y) for name in layout.arm_areas["left"] for x in np.linspace(*layout.area(name).x_m, 9)
                  for y in np.linspace(*layout.area(name).y_m, 7)]  # fmt: skip
    x, y = max(candidates, key=lambda c: np.min(np.hypot(apples[:, 0] - c[0], apples[:, 1] - c[1])))
    assert np.min(np.hypot(apples[:, 0] - x, apples[:, 1] - y)) > 0.1
    target = np.array([x, y, layout.table_height_m + 0.05])
    reply = planner.plan_pick("left", target)
    assert reply.success, reply.reason

    arm = planner.kin.arm("left")
    links = {link.name: link for link in core.cell.articulation.links}
    worst = 0.0
    for segment in reply.segments[:2]:  # to the pre-grasp, then down to the target
        traj = segment.trajectory
        for k in range(int(np.ceil(traj.duration_s / core.dt_s)) + 1):
            q, v = timing.evaluate(traj, (k + 1) * core.dt_s)
            core.command(proto.JointCommand(header=Header(), arm="left", names=list(arm.joint_names),
                                            position_rad=q.tolist(), velocity_rad_s=v.tolist()))  # fmt: skip
            core.step()
            measured = np.array(core.arms["left"].joint_state(Header()).position_rad)
            worst = max(worst, float(np.max(np.abs(measured - q))))
    for _ in range(60):
        core.step()
    assert worst < 0.03, f"the twin's arm lagged the trajectory by {worst:.3f} rad"
    gripper = np.array(links[arm.spec.ee_link].entity.pose.p)
    assert np.linalg.norm(gripper - target) < 0.01, (gripper, target)
    measured = np.array(core.arms["left"].joint_state(Header()).position_rad)
    assert np.allclose(planner.end_effector("left", measured).position_m, gripper, atol=1e-4)


def _task_motion(cell_file, supervise, cell_bus, wait_until, **options):
    """A planner service, and the task's motions through it once it plans from the arms' joint states
    (both at home, heard by the planner and by the motions as the task's subscription hears them)."""
    from services.task.motion import BusMotion

    cf = cell_file([PLANNER])
    supervise(cf)
    bus = cell_bus(cf.cell, cf.endpoint, service="task")
    assert wait_until(lambda: topics.alive_key(cf.cell, "planner") in bus.alive(topics.alive_pattern(cf.cell)), 60.0)
    kin = RobotKinematics.load("baxter")
    motion = BusMotion(bus, cf.cell, "planner", "baxter", timeout_s=10.0, **options)
    publishers = {arm: bus.publisher(topics.JOINT_STATE, arm) for arm in ("left", "right")}

    def home_plan():
        for arm, pub in publishers.items():
            pub.publish(_joint_state(kin, arm))
        plan = motion.home("left")
        return plan if plan.trajectory is not None else None

    assert wait_until(home_plan, 20.0, 0.2), "no plan from the joint states"
    for arm in publishers:
        motion.on_joint_state("", _joint_state(kin, arm))
    return motion, kin


def test_the_task_plans_around_the_worker_and_without_it_when_it_must(cell_file, supervise, cell_bus, wait_until):
    """The task's motions over the bus (``services.task.motion.BusMotion``): with the worker in the way,
    the motion keeps the clearance from it; with the worker on the goal, the same motion is planned
    without it (the cell still moves, as it did before it looked at the worker) and that is counted."""
    from services.planner.collision import CollisionScene, Obstacle, RobotGeometry, densify
    from services.task.worker import capsule

    motion, kin = _task_motion(cell_file, supervise, cell_bus, wait_until)
    left = kin.arm("left")
    target = np.array([0.35, 0.10, 0.90])
    straight = np.array([left.fk(left.home_rad, world=True).position_m, target])
    mid = straight.mean(axis=0)
    forearm = capsule("forearm_right", mid - [0.0, 0.1, 0.0], mid + [0.0, 0.1, 0.0], 0.045)
    clearance = 0.10
    motion.around([forearm], clearance, 2.0)
    plan = motion.to_point("left", target)
    assert plan.trajectory is not None, plan.reason
    assert (motion.detours_planned, motion.detours_refused) == (1, 0)
    path = np.array([p.position_rad for p in plan.trajectory.points])
    assert np.linalg.norm(left.fk(path[-1], world=True).position_m - target) < 2e-3
    scene = CollisionScene(RobotGeometry(kin), "left", kin.arm("right").home_rad,
                           [Obstacle.from_shape(forearm, clearance)], margin_m=0.01)  # fmt: skip
    relax = 0.3  # the planner's relax_radius_rad
    kept = [q for q in densify(path, 0.005) if min(np.linalg.norm(q - path[0]), np.linalg.norm(q - path[-1])) > relax]
    assert kept and all(scene.valid(q) for q in kept), "the motion keeps the clearance from the worker"
    assert scene.first_invalid(path[[0, -1]], 0.005) is not None, "the straight motion would not have"

    # The worker's hand beside the goal, within the clearance: the motion may end there.
    beside = target + [0.0, 0.13, 0.0]
    motion.around([capsule("hand_right", beside, beside, 0.05)], clearance, 2.0)
    plan = motion.to_point("left", target)
    assert plan.trajectory is not None and (motion.detours_planned, motion.detours_refused) == (2, 0), motion.last_refusal
    # The worker's hand on the goal: no motion keeps clear of it, so the motion is planned without it.
    motion.around([capsule("hand_right", target, target, 0.05)], clearance, 2.0)
    plan = motion.to_point("left", target)
    assert plan.trajectory is not None, plan.reason
    assert motion.detours_refused == 1 and "goal_in_collision" in motion.last_refusal
    assert motion.refusals == {"goal_in_collision": 1}
    motion.around([], clearance)
    assert motion.home("left").trajectory is not None and motion.detours_planned + motion.detours_refused == 3


def test_the_task_watches_a_running_motion_against_the_worker(cell_file, supervise, cell_bus, wait_until):
    """``BusMotion.blocked_ahead`` through the planner's ``check`` query: a motion that a forearm has come
    across is blocked by it (and named), one the forearm is far from is not, and only the stretch ahead
    counts; ``around_only`` never falls back to a motion without the worker; ``hold`` stays at the joints."""
    from services.task.worker import capsule

    motion, kin = _task_motion(cell_file, supervise, cell_bus, wait_until, watch_horizon_s=1.0, watch_clearance_m=0.03)
    bus = motion.bus
    left = kin.arm("left")
    target = np.array([0.35, 0.10, 0.90])
    traj = motion.to_point("left", target).trajectory  # no worker yet: the straight way
    assert traj is not None and traj.duration_s > 1.0 and len(traj.tool_path_m) == len(traj.points)
    tool = np.asarray(traj.tool_path_m)
    assert motion.blocked_ahead("left", traj, 0.0) == "", "no worker: nothing is watched"

    # A forearm across the tool's path 0.5 s in.
    k = next(i for i, p in enumerate(traj.points) if p.time_from_start_s >= 0.5)
    across = capsule("forearm_right", tool[k] - [0.0, 0.12, 0.0], tool[k] + [0.0, 0.12, 0.0], 0.045)
    motion.around([across], 0.10, 2.0, watch=[across])
    met = motion.blocked_ahead("left", traj, 0.0)
    assert "obstacle:forearm_right" in met and met == motion.last_block
    assert (motion.watch_checks, motion.watch_blocked) == (1, 1)
    # Past it (the arm's joints there), the stretch ahead is clear.
    end = traj.points[-1].position_rad
    motion.on_joint_state("", proto.JointState(header=Header(), arm="left", names=list(left.joint_names), position_rad=end))
    assert motion.blocked_ahead("left", traj, traj.duration_s - 0.05) == "" and motion.watch_checks == 2
    # With the arm at the forearm now, the last stretch from there meets it; the stretch alone does not
    # (``from_now=False``: how a retreat's end is checked).
    at = traj.points[k].position_rad
    motion.on_joint_state("", proto.JointState(header=Header(), arm="left", names=list(left.joint_names), position_rad=at))
    assert "obstacle:forearm_right" in motion.blocked_ahead("left", traj, traj.duration_s - 0.05)
    assert motion.blocked_ahead("left", traj, traj.duration_s - 0.05, from_now=False) == ""
    checks = motion.watch_checks
    motion.on_joint_state("", proto.JointState(header=Header(), arm="left", names=list(left.joint_names), position_rad=end))

    # A forearm 2 m away is not asked about at all.
    far = capsule("forearm_right", tool[k] + [2.0, 0.0, 0.0], tool[k] + [2.0, 0.2, 0.0], 0.045)
    motion.around([far], 0.10, 2.0, watch=[far])
    assert motion.blocked_ahead("left", traj, 0.0) == "" and motion.watch_checks == checks

    # The hand on the goal: no motion around it, and none without it in its place.
    hand = capsule("hand_right", target, target, 0.05)
    motion.around([hand], 0.10, 2.0, watch=[hand])
    plan = motion.around_only("left", ("point", target))
    assert plan.trajectory is None and "goal_in_collision" in plan.reason

    held = motion.hold("left").trajectory
    assert held is not None and [p.position_rad for p in held.points] == [list(end), list(end)]
    assert held.joint_names == list(left.joint_names) and held.duration_s > 0

    # A check the planner cannot act on is answered with the reason, and the watch counts it.
    check_key = motion.check_key
    bad = proto.PathCheckRequest(header=Header(), arm="left", path_rad=[[0.0, 1.0]], obstacles=[hand])
    reply = bus.request(check_key, bad, proto.PathCheckReply, timeout_s=10.0)
    assert not reply.success and reply.failure is PlanFailure.INVALID_REQUEST and "7 joint values" in reply.reason
