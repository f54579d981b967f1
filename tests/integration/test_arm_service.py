"""The arm service with the sim driver drives the twin's Baxter over the bus: it follows a trajectory
under a permit, holds when permits stop coming, the emergency stop is engaged or the worker touches it
(a protective stop), and continues after."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

import proto
from proto import ArmSafety, ExecutionState, Flag, Header, SafetyState, topics
from tests.fixtures.trajectories import cosine_line
from twin.robots import robot_spec

ARM = "left"


def _cell(cell_file):
    return cell_file([
        {"name": "twin", "module": "services.twin", "restart": {"policy": "never"},
         "config": {"render": False, "worker": False, "robot": "baxter"},
         "inputs": {"joint_command": "arm/joint_command", "gripper_command": "arm/gripper_command"}},
        {"name": "arm", "module": "services.arm", "restart": {"policy": "never"},
         "config": {"robot": "baxter", "arms": [ARM], "collision_stop_s": 1.5},
         "inputs": {"safety": "*/safety", "trajectory": "*/trajectory", "estop": "*/estop",
                    "joint_state": "twin/joint_state", "gripper_state": "twin/gripper_state",
                    "collision": "*/collision"}},
    ])  # fmt: skip


class Permits:
    """Publishes a GO permit for the arm at 50 Hz while ``on`` is set."""

    def __init__(self, bus):
        self.pub = bus.publisher(topics.SAFETY)
        self.on = threading.Event()
        self.scale = 1.0
        self._quit = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self._quit.wait(0.02):
            if self.on.is_set():
                flag = Flag.GO if self.scale > 0 else Flag.STOP
                self.pub.publish(SafetyState(header=Header(), valid_for_s=0.1, arms=[
                    ArmSafety(arm=ARM, min_distance_m=2.0, flag=flag, speed_scale=self.scale)]))  # fmt: skip

    def close(self):
        self._quit.set()
        self.thread.join(2)


@pytest.fixture
def running_arm(cell_file, supervise, cell_bus):
    cf = _cell(cell_file)
    supervise(cf)
    bus = cell_bus(cf.cell, cf.endpoint, service="probe")
    joints = bus.subscribe(bus.key(topics.JOINT_STATE, ARM, service="twin"), proto.JointState, qos=topics.Qos.SENSOR)
    status = bus.subscribe(bus.key(topics.ARM_STATUS, ARM, service="arm"), proto.ArmStatus, qos=topics.Qos.SENSOR)
    assert status.recv(timeout_s=60.0) is not None, "the arm service never reported"
    # The arm may report before the twin is up (on a loaded machine, seconds before): wait for both.
    assert joints.recv(timeout_s=60.0) is not None, "the twin never published a joint state"
    permits = Permits(bus)
    yield bus, joints, status, permits
    permits.close()


def _latest(sub, timeout_s=2.0):
    msg = sub.recv(timeout_s=timeout_s)
    while (newer := sub.try_recv()) is not None:
        msg = newer
    return msg


def _wait_state(status, states, timeout_s):
    deadline = time.monotonic() + timeout_s
    seen = None
    while time.monotonic() < deadline:
        seen = status.recv(timeout_s=0.5)
        if seen is not None and seen.state in states:
            return seen
    raise AssertionError(f"arm never reached {states}; last status {seen}")


def _wait_permit(status, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        seen = status.recv(timeout_s=0.5)
        if seen is not None and seen.permit:
            return
    raise AssertionError("the arm never had a permit")


def test_the_arm_follows_a_trajectory_holds_without_permits_and_continues(running_arm):
    bus, joints, status, permits = running_arm
    names = list(robot_spec("baxter").arms[ARM].joint_names)
    q0 = np.array(_latest(joints).position_rad)
    q1 = q0 + np.array([0.4, -0.2, 0.3, 0.3, -0.3, 0.2, 0.4])
    traj_pub = bus.publisher(topics.TRAJECTORY, ARM)

    # Without a permit, a trajectory is taken but the arm holds still.
    traj_pub.publish(cosine_line(q0, q1, 1.5, n=16, arm=ARM, joint_names=names))
    held = _wait_state(status, {ExecutionState.HELD}, 5.0)
    assert not held.permit and held.reason == "no valid safety permit"
    time.sleep(0.5)
    assert np.abs(np.array(_latest(joints).position_rad) - q0).max() < 0.01

    # With permits it runs to the end, where the twin's arm arrives.
    permits.on.set()
    _wait_state(status, {ExecutionState.DONE}, 10.0)
    time.sleep(0.5)
    assert np.abs(np.array(_latest(joints).position_rad) - q1).max() < 0.02

    # Back again; the permits stop half-way: the arm holds there, then continues when they come back.
    traj_pub.publish(cosine_line(q1, q0, 2.0, n=16, arm=ARM, joint_names=names))
    _wait_state(status, {ExecutionState.MOVING}, 5.0)
    time.sleep(0.8)
    permits.on.clear()
    stopped = _wait_state(status, {ExecutionState.HELD}, 2.0)
    assert 0.0 < stopped.progress_s < 2.0
    time.sleep(0.4)  # the twin's joints settle on the held set point
    a = np.array(_latest(joints).position_rad)
    time.sleep(0.8)
    b = _latest(joints)
    assert np.abs(np.array(b.position_rad) - a).max() < 2e-3 and np.abs(b.velocity_rad_s).max() < 0.02
    assert np.abs(a - q0).max() > 0.05 and np.abs(a - q1).max() > 0.05  # part-way
    permits.on.set()
    _wait_state(status, {ExecutionState.DONE}, 10.0)
    time.sleep(0.5)
    assert np.abs(np.array(_latest(joints).position_rad) - q0).max() < 0.02


def test_the_emergency_stop_holds_the_arm_until_released(running_arm):
    bus, joints, status, permits = running_arm
    names = list(robot_spec("baxter").arms[ARM].joint_names)
    estop = bus.publisher(topics.ESTOP)
    permits.on.set()
    _wait_permit(status, 5.0)  # else the arm may hold for want of a permit before the e-stop comes
    q0 = np.array(_latest(joints).position_rad)
    q1 = q0 + 0.3
    bus.publisher(topics.TRAJECTORY, ARM).publish(
        cosine_line(q0, q1, 2.0, n=16, arm=ARM, joint_names=names))
    _wait_state(status, {ExecutionState.MOVING}, 5.0)
    estop.publish(proto.EStopEvent(header=Header(), engaged=True, reason="test"))
    held = _wait_state(status, {ExecutionState.HELD}, 2.0)
    assert held.estop and held.reason == "emergency stop"
    time.sleep(1.0)
    assert _latest(status).state is ExecutionState.HELD  # a permit does not override the e-stop
    estop.publish(proto.EStopEvent(header=Header(), engaged=False, reason="test"))
    _wait_state(status, {ExecutionState.DONE}, 10.0)
    time.sleep(0.5)
    assert np.abs(np.array(_latest(joints).position_rad) - q1).max() < 0.02


def test_a_contact_with_the_worker_makes_a_protective_stop_then_the_arm_continues(running_arm):
    bus, joints, status, permits = running_arm
    names = list(robot_spec("baxter").arms[ARM].joint_names)
    permits.on.set()
    q0 = np.array(_latest(joints).position_rad)
    q1 = q0 + 0.3
    bus.publisher(topics.TRAJECTORY, ARM).publish(cosine_line(q0, q1, 2.0, n=16, arm=ARM, joint_names=names))
    _wait_state(status, {ExecutionState.MOVING}, 5.0)
    contacts = bus.publisher(topics.COLLISION)
    # A contact with the other arm does not stop this one.
    contacts.publish(proto.CollisionEvent(header=Header(), human_link="hand_left", robot_link="right_wrist", arm="right"))
    time.sleep(0.3)
    assert _latest(status).state is ExecutionState.MOVING
    contacts.publish(proto.CollisionEvent(header=Header(), human_link="hand_right", robot_link="left_wrist", arm=ARM))
    t0 = time.monotonic()
    held = _wait_state(status, {ExecutionState.HELD}, 2.0)
    assert held.reason == "protective stop after a contact with the worker"
    time.sleep(0.8)
    assert _latest(status).state is ExecutionState.HELD  # permits keep coming, yet it holds for 1.5 s
    moving = _wait_state(status, {ExecutionState.MOVING, ExecutionState.DONE}, 3.0)
    assert time.monotonic() - t0 >= 1.3 and moving is not None
    _wait_state(status, {ExecutionState.DONE}, 10.0)
    time.sleep(0.5)
    assert np.abs(np.array(_latest(joints).position_rad) - q1).max() < 0.02


def test_in_lockstep_each_step_waits_for_the_safety_verdict_judged_at_it(cell_file, supervise, cell_bus):
    # The probe plays a lockstep safety service that is slow to judge: each tick's verdict, stamped with
    # the tick's sim_step, goes out DELAY_S after the tick. The arm answers a step only once it has it.
    delay_s = 0.15
    cf = cell_file([
        {"name": "twin", "module": "services.twin", "restart": {"policy": "never"},
         "config": {"render": False, "worker": False, "robot": "baxter", "mode": "lockstep", "lockstep_services": ["arm"]},
         "inputs": {"joint_command": "arm/joint_command", "gripper_command": "arm/gripper_command",
                    "step_done": "*/step_done"}},
        {"name": "arm", "module": "services.arm", "restart": {"policy": "never"},
         "config": {"robot": "baxter", "arms": [ARM]},
         "inputs": {"safety": "*/safety", "joint_state": "twin/joint_state", "gripper_state": "twin/gripper_state",
                    "clock": "twin/clock"}},
    ])  # fmt: skip
    supervise(cf)
    bus = cell_bus(cf.cell, cf.endpoint, service="probe")
    verdicts = bus.publisher(topics.SAFETY)
    lock = threading.Lock()
    ticks: dict[int, tuple[int, float]] = {}  # step -> its sim_step, when it came (monotonic)
    judged: dict[int, float] = {}  # sim_step -> when its verdict went out
    answered: dict[int, float] = {}  # step -> when the arm first answered it

    def judge(sim_step: int) -> None:
        with lock:
            judged[sim_step] = time.monotonic()
        verdicts.publish(SafetyState(header=Header(sim_step=sim_step), valid_for_s=0.1, arms=[
            ArmSafety(arm=ARM, min_distance_m=2.0, flag=Flag.GO, speed_scale=1.0)]))  # fmt: skip

    def on_clock(key, tick):
        with lock:
            if tick.mode != "lockstep" or tick.step in ticks:
                return  # a repeat of a tick still waited for
            ticks[tick.step] = (tick.header.sim_step, time.monotonic())
        threading.Timer(delay_s, judge, args=(tick.header.sim_step,)).start()

    def on_done(key, msg):
        with lock:
            answered.setdefault(msg.step, time.monotonic())

    def after_first_verdict() -> list[int]:
        """The answered steps that came well after the first verdict: the arm has verdicts to wait for."""
        with lock:
            first = min(judged.values(), default=float("inf"))
            return [k for k in sorted(answered) if ticks[k][1] > first + 0.05]

    bus.subscribe_stream(topics.CLOCK, "twin", callback=on_clock)
    bus.subscribe_stream(topics.STEP_DONE, "arm", callback=on_done)
    deadline = time.monotonic() + 90.0
    while time.monotonic() < deadline and len(after_first_verdict()) < 8:
        time.sleep(0.1)
    steps = after_first_verdict()
    assert len(steps) >= 8, f"{len(answered)} steps answered, {len(steps)} after the first verdict"
    with lock:
        for step in steps:
            sim_step, _ = ticks[step]
            assert sim_step in judged and answered[step] >= judged[sim_step], (step, sim_step)
        # Each waited about as long as the verdict took: the twin's steps are as slow as its safety.
        gaps = [answered[k] - ticks[k][1] for k in steps]
        assert min(gaps) >= delay_s * 0.9, gaps
