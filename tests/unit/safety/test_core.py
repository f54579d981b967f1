"""The safety verdict with the twin's Baxter at home (real forward kinematics): GO when the worker is far,
SLOW then STOP as a hand or the whole body approaches; STOP when a stream goes stale, when a required
service is not alive, at start before data; malformed inputs are rejected and change nothing."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from common.layout import PICKING_V1
from proto import Flag, HandIntent, Header, JointState, SafetyLevel, Skeleton, SkeletonJoint
from proto.sensors import BODY_JOINTS
from services.safety.config import Config, HumanConfig, SeparationConfig
from services.safety.core import BadJointState, BadSkeleton, SafetyCore
from services.safety.robot import RobotGeometry
from twin.robots import robot_spec
from twin.worker.body import OPEN, BodyModel, hand_rotation
from twin.worker.participant import Participant

SPEC = robot_spec("baxter")
DT = 1 / 30
ARMS = ("left", "right")


@pytest.fixture(scope="module")
def robot() -> RobotGeometry:
    return RobotGeometry.from_spec(SPEC, PICKING_V1)


@pytest.fixture(scope="module")
def grippers(robot) -> dict[str, np.ndarray]:
    for side in ARMS:
        robot.set_arm(side, SPEC.arms[side].home_rad)
    robot.update()
    return {side: robot.link_pose(SPEC.arms[side].ee_link)[1] for side in ARMS}


def standing_joints(stand_xy) -> dict[str, np.ndarray]:
    """The twin's worker model standing at ``stand_xy`` facing the robot (+y), hands low in front."""
    body = BodyModel(Participant(seed=0))
    stand = np.array([stand_xy[0], stand_xy[1], 0.0])
    wrists = {"left": stand + [0.2, 0.3, 0.85], "right": stand + [-0.2, 0.3, 0.85]}
    rot = {s: hand_rotation((0, 1, 0), 0.3) for s in ARMS}
    pose = body.pose(stand, (0, 1, 0), wrists, rot, {"left": OPEN, "right": OPEN})
    return {n: pose.joints[i].copy() for i, n in enumerate(BODY_JOINTS)}


def reaching(joints: dict[str, np.ndarray], tip) -> dict[str, np.ndarray]:
    """The same body with its left arm stretched so that the left hand's tip is at ``tip``."""
    out = dict(joints)
    shoulder = joints["shoulder_left"]
    tip = np.asarray(tip, float)
    along = tip - shoulder
    out["elbow_left"] = shoulder + 0.45 * along
    out["wrist_left"] = shoulder + 0.85 * along
    out["hand_left"] = shoulder + 0.93 * along
    out["hand_tip_left"] = tip
    out["thumb_left"] = shoulder + 0.92 * along + np.array([0.0, 0.0, 0.03])
    return out


def skeleton(joints: dict[str, np.ndarray], *, untracked=(), body_id: int = 1, frame_id: str = "world") -> Skeleton:
    return Skeleton(
        header=Header(frame_id=frame_id),
        body_id=body_id,
        joints=[
            SkeletonJoint(name=n, xyz_m=tuple(float(v) for v in p), tracked=n not in untracked,
                          confidence=0.3 if n in untracked else 1.0)  # fmt: skip
            for n, p in joints.items()
        ],
    )


def joint_state(side: str, q=None, qd=None) -> JointState:
    arm = SPEC.arms[side]
    return JointState(
        header=Header(),
        arm=side,
        names=list(arm.joint_names),
        position_rad=list(arm.home_rad if q is None else q),
        velocity_rad_s=[0.0] * 7 if qd is None else list(qd),
    )


def feed(core: SafetyCore, joints, t: float, **kw) -> None:
    core.on_skeleton(skeleton(joints, **kw), t)
    for side in ARMS:
        core.on_joint_state(joint_state(side), t)


def verdicts(core: SafetyCore, t: float) -> dict[str, object]:
    return {v.arm: v for v in core.evaluate(t)}


def still(core: SafetyCore, joints, t0: float = 0.0, frames: int = 5, **kw) -> float:
    """Feed ``frames`` identical frames (so that speeds are measured, at 0); the time of the last."""
    for k in range(frames):
        feed(core, joints, t0 + k * DT, **kw)
    return t0 + (frames - 1) * DT


def test_go_when_the_worker_is_far(robot):
    core = SafetyCore(Config(), robot)
    t = still(core, standing_joints((0.0, -2.5)))
    for v in verdicts(core, t).values():
        assert v.flag is Flag.GO and v.speed_scale == 1.0 and v.level is SafetyLevel.SAFE
        assert v.min_distance_m > 1.5 and v.reason == ""
        assert v.human_speed_m_s == 0.0 and v.robot_speed_m_s == 0.0
        assert v.closest_human_link and v.closest_robot_link.startswith(v.arm[0])
        human_point, robot_point = (np.array(p) for p in v.closest_points_m)
        assert np.linalg.norm(robot_point - human_point) == pytest.approx(v.min_distance_m, abs=1e-9)


def test_slow_then_stop_as_a_hand_reaches_for_the_left_gripper(robot, grippers):
    core = SafetyCore(Config(), robot)
    body = standing_joints((0.4, -1.4))
    start = grippers["left"] + np.array([0.0, -1.2, 0.0])
    t = still(core, reaching(body, start))
    flags, scales = [], []
    for k in range(1, 61):  # 0.6 m/s along -y toward the gripper, 2 s
        t += DT
        feed(core, reaching(body, start + np.array([0.0, 0.02 * k, 0.0])), t)
        v = verdicts(core, t)
        flags.append(v["left"].flag)
        scales.append(v["left"].speed_scale)
        assert v["right"].flag is Flag.GO, v["right"]  # the other arm is far from the hand
    # GO, then SLOW, then STOP, and never back while the hand comes nearer; the scale only falls.
    first_slow, first_stop = flags.index(Flag.SLOW), flags.index(Flag.STOP)
    assert 0 < first_slow < first_stop
    assert set(flags[:first_slow]) == {Flag.GO} and set(flags[first_slow:first_stop]) == {Flag.SLOW}
    assert set(flags[first_stop:]) == {Flag.STOP}
    assert np.all(np.diff(scales) <= 1e-12) and 0 < scales[first_stop - 1] < 1
    assert v["left"].closest_human_link in ("hand_left", "thumb_left") and v["left"].level is SafetyLevel.DANGER


def test_either_criterion_can_be_switched_off_but_not_the_fail_safe(robot, grippers):
    # The hand of the test above, 2 cm short of the gripper, moving: with the separation monitor alone,
    # or the force criterion alone, the arm still stops; with neither (the experiment's robot that, like
    # HIP's YuMi, had only its protective stop at contact) it keeps going, the figures still reported;
    # a stale skeleton stops it all the same.
    def near_verdict(cfg: Config):
        core = SafetyCore(cfg, robot)
        body = standing_joints((0.4, -1.4))
        tip = grippers["left"] + np.array([0.0, -0.3, 0.0])
        t = still(core, reaching(body, tip))
        for k in range(1, 15):  # 0.6 m/s toward the gripper, to 2 cm short of it
            t += DT
            feed(core, reaching(body, tip + np.array([0.0, 0.02 * k, 0.0])), t)
        return core, t, verdicts(core, t)["left"]

    no_force = dataclasses.replace(Config().force, enabled=False)
    no_separation = dataclasses.replace(Config().separation, enabled=False)
    _, _, v = near_verdict(Config(force=no_force))
    assert v.flag is Flag.STOP and "inside the protective distance" in v.reason and v.level is SafetyLevel.SAFE
    _, _, v = near_verdict(Config(separation=no_separation))
    assert v.flag is Flag.STOP and v.level is SafetyLevel.DANGER and "protective" not in v.reason
    core, t, v = near_verdict(Config(force=no_force, separation=no_separation))
    assert v.flag is Flag.GO and v.speed_scale == 1.0 and v.level is SafetyLevel.SAFE and v.reason == ""
    assert v.min_distance_m < 0.1 and v.superposed_force_n > 100 and v.protective_distance_m > v.min_distance_m
    for side in ARMS:
        core.on_joint_state(joint_state(side), t + 0.5)
    stale = verdicts(core, t + 0.5)["left"]
    assert stale.flag is Flag.STOP and "skeleton stale" in stale.reason


def test_stop_inside_the_protective_distance_of_a_body_walking_in(robot):
    """Every joint moves at 0.6 m/s toward the robot: S_p = 0.6 (T_r + T_s) + Z_d + Z_r = 0.235 m (robot
    at rest, the skeleton judged at its own time) for every link, and STOP comes exactly inside it. Speeds
    as magnitudes here; the default, directional, counts what closes in (checked at the end)."""
    cfg = Config(separation=SeparationConfig(directional_speeds=False))
    core = SafetyCore(cfg, robot)
    directional = SafetyCore(Config(), robot)
    body = standing_joints((0.45, -2.0))
    t = still(core, body)
    still(directional, body)
    closing = []
    seen = set()
    for k in range(1, 100):
        t += DT
        moved = {n: p + np.array([0.0, 0.02 * k, 0.0]) for n, p in body.items()}
        feed(core, moved, t)
        feed(directional, moved, t)
        v = verdicts(core, t)["left"]
        if k < 30:
            continue  # the velocity filter settles (time constant 0.1 s)
        assert v.human_speed_m_s == pytest.approx(0.6, rel=1e-3)
        w = verdicts(directional, t)["left"]  # the component along the line to the robot: no more
        assert 0.0 <= w.human_speed_m_s <= 0.6 + 1e-6
        assert w.protective_distance_m == pytest.approx(w.human_speed_m_s * 0.3 + 0.055, rel=1e-6)
        closing.append(w.human_speed_m_s)
        assert v.protective_distance_m == pytest.approx(0.6 * 0.3 + 0.05 + 0.005, rel=1e-3)
        inside = v.min_distance_m <= v.protective_distance_m
        assert (v.flag is Flag.STOP) == (inside or v.level is SafetyLevel.DANGER)
        if inside:
            assert "inside the protective distance" in v.reason
        seen.add(v.flag)
    assert seen == {Flag.GO, Flag.SLOW, Flag.STOP}
    assert min(closing) < 0.5  # the links' lines to the robot are not all along the walk


def test_the_robots_own_speed_widens_the_protective_distance(robot):
    core = SafetyCore(Config(separation=SeparationConfig(directional_speeds=False)), robot)
    t = still(core, standing_joints((0.4, -1.2)))
    qd = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    qd[0] = 1.0  # s0 turns the whole left arm about a vertical axis
    core.on_joint_state(joint_state("left", qd=qd), t)
    v = verdicts(core, t)["left"]
    assert v.robot_speed_m_s > 0.2
    # S_r + S_s = v_r (T_r + T_s / 2) = 0.2 v_r; the human stands still: S_h = 0.
    assert v.protective_distance_m == pytest.approx(0.2 * v.robot_speed_m_s + 0.055, rel=1e-6)


def test_a_constant_human_speed_can_be_configured(robot):
    cfg = Config(separation=SeparationConfig(human_speed_m_s=1.6))
    core = SafetyCore(cfg, robot)
    t = still(core, standing_joints((0.0, -2.5)))
    for v in verdicts(core, t + 0.05).values():
        # 1.6 m/s over T_r + T_s plus the skeleton's 0.05 s age.
        assert v.human_speed_m_s == 1.6
        assert v.protective_distance_m == pytest.approx(1.6 * 0.35 + 0.055)


def test_stop_at_start_until_every_stream_has_data(robot):
    core = SafetyCore(Config(), robot)
    for v in core.evaluate(0.0):
        assert v.flag is Flag.STOP and v.speed_scale == 0.0 and v.level is SafetyLevel.DANGER
        assert "no skeleton yet" in v.reason and f"no joint state for the {v.arm} arm" in v.reason
    core.on_skeleton(skeleton(standing_joints((0.0, -2.5))), 0.0)
    core.on_joint_state(joint_state("left"), 0.0)
    v = verdicts(core, 0.0)
    assert v["right"].flag is Flag.STOP and "no joint state for the right arm" in v["right"].reason
    assert "skeleton" not in v["left"].reason


def test_stop_when_the_skeleton_stream_goes_stale(robot):
    cfg = Config()
    core = SafetyCore(cfg, robot)
    t = still(core, standing_joints((0.0, -2.5)))
    for side in ARMS:
        core.on_joint_state(joint_state(side), t + 0.3)  # the robot keeps reporting
    assert {v.flag for v in core.evaluate(t + cfg.skeleton_deadline_s - 0.01)} == {Flag.GO}
    for v in core.evaluate(t + cfg.skeleton_deadline_s + 0.01):
        assert v.flag is Flag.STOP and v.speed_scale == 0.0
        assert "skeleton stale" in v.reason
        assert v.min_distance_m > 1.5  # still measured from the last frame
    # Fresh frames again: GO again.
    feed(core, standing_joints((0.0, -2.5)), t + 0.5)
    feed(core, standing_joints((0.0, -2.5)), t + 0.5 + DT)
    assert {v.flag for v in core.evaluate(t + 0.5 + DT)} == {Flag.GO}


def test_stop_only_the_arm_whose_joint_state_goes_stale(robot):
    cfg = Config()
    core = SafetyCore(cfg, robot)
    t = still(core, standing_joints((0.0, -2.5)))
    later = t + cfg.joint_state_deadline_s + 0.02
    core.on_skeleton(skeleton(standing_joints((0.0, -2.5))), later)
    core.on_joint_state(joint_state("right"), later)
    v = verdicts(core, later)
    assert v["left"].flag is Flag.STOP and "left joint state stale" in v["left"].reason
    assert v["right"].flag is Flag.GO


def test_stop_when_a_required_service_is_not_alive(robot):
    core = SafetyCore(Config(), robot, required_services=["twin", "perception"])
    t = still(core, standing_joints((0.0, -2.5)))
    assert all("twin, perception not alive" in v.reason for v in core.evaluate(t))
    core.set_alive("twin", True)
    core.set_alive("perception", True)
    assert {v.flag for v in core.evaluate(t)} == {Flag.GO}
    core.set_alive("perception", False)
    for v in core.evaluate(t):
        assert v.flag is Flag.STOP and v.reason == "perception not alive"


def test_a_wired_intent_stream_must_be_fresh(robot):
    cfg = Config()
    core = SafetyCore(cfg, robot, intent_wired=True)
    t = still(core, standing_joints((0.0, -2.5)))
    assert all("no hand intent yet" in v.reason for v in core.evaluate(t))
    core.on_intent(HandIntent(header=Header(), hand="left"), t)
    assert {v.flag for v in core.evaluate(t)} == {Flag.GO}
    late = t + cfg.intent_deadline_s + 0.01
    core.on_skeleton(skeleton(standing_joints((0.0, -2.5))), late)
    for side in ARMS:
        core.on_joint_state(joint_state(side), late)
    assert all("intent stale" in v.reason and v.flag is Flag.STOP for v in core.evaluate(late))


def test_malformed_skeletons_are_rejected_counted_and_change_nothing(robot):
    core = SafetyCore(Config(), robot)
    body = standing_joints((0.0, -2.5))
    t = still(core, body)
    before = verdicts(core, t)["left"]
    near = reaching(body, (0.84, 0.0, 1.0))  # would be inside the protective distance if taken
    bad = [
        skeleton({n: p for n, p in near.items() if n != "wrist_left"}),
        skeleton({**near, "hand_tip_left": np.array([np.nan, 0.0, 1.0])}),
        skeleton({**near, "elbow_left": np.array([0.0, 1e9, 1.0])}),
        skeleton(near, frame_id="kinect"),
    ]
    duplicated = skeleton(near)
    duplicated.joints.append(duplicated.joints[0])
    bad.append(duplicated)
    reasons = []
    for msg in bad:
        with pytest.raises(BadSkeleton) as err:
            core.on_skeleton(msg, t + DT)
        reasons.append(err.value.reason)
    with pytest.raises(BadSkeleton, match="not newer"):
        core.on_skeleton(skeleton(near), t)  # the same time again
    assert core.rejected == len(bad) + 1
    assert "missing joints wrist_left" in reasons[0] and "world" in reasons[3] and "twice" in reasons[4]
    after = verdicts(core, t)["left"]
    assert after.flag is Flag.GO and after.min_distance_m == pytest.approx(before.min_distance_m)


def test_malformed_joint_states_are_rejected(robot):
    core = SafetyCore(Config(), robot)
    yumi_names = JointState(header=Header(), arm="left", names=[f"yumi_joint_{i}_l" for i in range(1, 8)],
                            position_rad=[0.0] * 7, velocity_rad_s=[0.0] * 7)  # fmt: skip
    short = joint_state("left")
    short.position_rad = short.position_rad[:5]
    nan = joint_state("left", q=[np.nan] + [0.0] * 6)
    for msg, match in ((yumi_names, "missing"), (short, "5 positions"), (nan, "not all numbers")):
        with pytest.raises(BadJointState, match=match):
            core.on_joint_state(msg, 0.0)
    assert core.rejected == 3 and core.joint_states == 0
    core.on_joint_state(JointState(header=Header(), arm="gantry", names=["x"], position_rad=[0.0]), 0.0)
    assert core.rejected == 3  # an arm not judged here is no error


def test_untracked_joints_count_with_a_growing_radius_and_the_standards_speed(robot, grippers):
    cfg = Config(human=HumanConfig(untracked_margin_m=0.05, untracked_growth_m_s=1.0, untracked_max_margin_m=0.2))
    body = reaching(standing_joints((0.4, -1.4)), grippers["left"] + np.array([0.0, -0.6, 0.0]))
    hand = ("wrist_left", "hand_left", "hand_tip_left", "thumb_left")

    def distance_after(untracked_frames: int) -> tuple[float, object]:
        core = SafetyCore(cfg, robot)
        t = still(core, body)
        for _ in range(untracked_frames):
            t += DT
            feed(core, body, t, untracked=hand)
        v = verdicts(core, t)["left"]
        assert v.closest_human_link in ("hand_left", "thumb_left", "forearm_left")
        return v.min_distance_m, v

    tracked, _ = distance_after(0)
    d1, v1 = distance_after(1)  # unseen for 1/30 s
    d3, _ = distance_after(3)  # 0.1 s
    d30, _ = distance_after(30)  # 1 s: capped
    assert tracked - d1 == pytest.approx(0.05 + DT, abs=1e-9)
    assert tracked - d3 == pytest.approx(0.05 + 3 * DT, abs=1e-9)
    assert tracked - d30 == pytest.approx(0.2, abs=1e-9)
    assert v1.human_speed_m_s == pytest.approx(1.6)  # an untracked joint's speed is unknown


def test_an_untracked_joint_moves_no_faster_than_its_rigid_group(robot, grippers):
    body = reaching(standing_joints((0.4, -1.4)), grippers["left"] + np.array([0.0, -0.6, 0.0]))
    core = SafetyCore(Config(), robot)
    t = still(core, body)
    # The fingertip and thumb are hidden, the wrist seen (still): the hand moves at most as the wrist
    # does plus the margin, 0.3 m/s, not at the standard's 1.6 m/s.
    for _ in range(3):
        t += DT
        feed(core, body, t, untracked=("hand_tip_left", "thumb_left"))
    v = verdicts(core, t)["left"]
    assert v.closest_human_link in ("hand_left", "thumb_left")
    assert v.human_speed_m_s == pytest.approx(Config().human.rigid_speed_margin_m_s)
    # Without the groups, the same frames count at 1.6 m/s and the protective distance grows by
    # (1.6 - 0.3) m/s x (T_r + T_s).
    plain = SafetyCore(Config(human=HumanConfig(rigid_groups=[])), robot)
    t = still(plain, body)
    for _ in range(3):
        t += DT
        feed(plain, body, t, untracked=("hand_tip_left", "thumb_left"))
    w = verdicts(plain, t)["left"]
    sep = Config().separation
    assert w.human_speed_m_s == pytest.approx(1.6)
    assert w.protective_distance_m - v.protective_distance_m == pytest.approx(
        1.3 * (sep.reaction_time_s + sep.stopping_time_s), abs=1e-6)


def test_the_rigid_group_bound_follows_the_fastest_measured_member():
    from services.safety.human import HumanTracker

    tracker = HumanTracker(HumanConfig())
    joints = standing_joints((0.0, -1.0))
    hidden = ("spine_shoulder", "thumb_right")
    velocity = {n: np.zeros(3) for n in joints}
    for n in ("head", "neck", "shoulder_left", "shoulder_right", "spine_base"):
        velocity[n] = np.array([0.4, 0.0, 0.0])  # the trunk sways at 0.4 m/s
    velocity["head"] = np.array([0.6, 0.0, 0.0])  # the head, furthest from the hips, at 0.6 m/s
    for n in ("wrist_right", "hand_right", "hand_tip_right", "thumb_right"):
        velocity[n] = np.array([0.0, 1.0, 0.0])  # the right hand reaches at 1 m/s
    for k in range(6):
        frame = {n: p + k * DT * velocity[n] for n, p in joints.items()}
        tracker.update(skeleton(frame, untracked=hidden), k * DT)
    bound = dict(zip(tracker.joint_names, tracker.speed_bounds(), strict=True))
    margin = HumanConfig().rigid_speed_margin_m_s
    assert bound["spine_shoulder"] == pytest.approx(0.6 + margin, abs=1e-6)
    assert bound["thumb_right"] == pytest.approx(1.0 + margin, abs=1e-6)
    assert np.isnan(bound["head"]) and np.isnan(bound["wrist_right"])  # measured: no bound needed
    # A group with nothing measured has no bound: the standard's speed applies.
    lost = HumanTracker(HumanConfig())
    trunk = ("spine_base", "spine_shoulder", "neck", "head", "shoulder_left", "shoulder_right")
    for k in range(3):
        lost.update(skeleton(joints, untracked=trunk), k * DT)
    assert np.isnan(lost.speed_bounds()[[lost.joint_names.index(n) for n in trunk]]).all()
    with pytest.raises(ValueError, match="not body joints"):
        HumanConfig(rigid_groups=[["head", "nose"]])


def test_a_stale_body_leaves_when_another_is_fresh(robot, grippers):
    core = SafetyCore(Config(), robot)
    near = reaching(standing_joints((0.4, -1.4)), grippers["left"] + np.array([0.0, -0.15, 0.0]))
    far = standing_joints((0.0, -2.5))
    core.on_skeleton(skeleton(near, body_id=7), 0.0)
    t = 0.0
    for k in range(12):
        t = k * DT
        core.on_skeleton(skeleton(far, body_id=8), t)
        for side in ARMS:
            core.on_joint_state(joint_state(side), t)
    # Body 7 was last seen 0.37 s ago, past the 0.2 s deadline, while body 8 is fresh: it has left.
    assert verdicts(core, t)["left"].min_distance_m > 1.5 and set(core.bodies) == {8}


def test_config_arms_must_be_the_robots():
    robot_arms = RobotGeometry.from_spec(SPEC, PICKING_V1)
    with pytest.raises(ValueError, match="middle"):
        SafetyCore(dataclasses.replace(Config(), arms=["left", "middle"]), robot_arms)
