"""The safety service as its own process over real Zenoh: a SafetyState for both arms at every skeleton
frame and between them; malformed skeletons rejected and counted while it goes on; STOP when the skeleton
stream goes stale, and while a required service's liveliness token is missing; in lockstep, each clock
tick answered after its verdict, with deadlines in simulated time."""

from __future__ import annotations

import sys
import threading
import time

import numpy as np

from proto import Flag, Header, JointState, SafetyState, Skeleton, SkeletonJoint, topics
from proto.sensors import BODY_JOINTS
from tests.conftest import endpoint
from twin.robots import robot_spec
from tests.fixtures.collect import Collector

SPEC = robot_spec("baxter")
FAR = {n: (0.1 * i % 0.4, -2.5, 0.05 * i) for i, n in enumerate(BODY_JOINTS)}  # a worker far from the robot


class Feeder:
    """Publishes Baxter's joint states at home and a far skeleton at 30 Hz from a thread, until paused."""

    def __init__(self, bus):
        self.bus = bus
        self.skeleton = bus.publisher(topics.SKELETON)
        self.joints = {side: bus.publisher(topics.JOINT_STATE, side) for side in SPEC.arms}
        self.skeletons_on = threading.Event()
        self.skeletons_on.set()
        self.skeletons_sent = 0
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._halt.wait(1 / 30):
            for side, pub in self.joints.items():
                arm = SPEC.arms[side]
                pub.publish(JointState(header=Header(), arm=side, names=list(arm.joint_names),
                                       position_rad=list(arm.home_rad), velocity_rad_s=[0.0] * 7))  # fmt: skip
            if self.skeletons_on.is_set():
                joints = [SkeletonJoint(name=n, xyz_m=p) for n, p in FAR.items()]
                self.skeleton.publish(Skeleton(header=Header(), body_id=1, joints=joints))
                self.skeletons_sent += 1

    def close(self) -> None:
        self._halt.set()
        self._thread.join(2)


def start_safety(spawn, make_bus, free_port, wait_until, cell: str, *overrides: str):
    ep = endpoint(free_port())
    bus = make_bus("feeder", cell=cell, listen=[ep])
    states, health = Collector(), Collector()
    bus.subscribe_stream(topics.SAFETY, service="safety", callback=states)
    bus.subscribe_stream(topics.HEALTH, service="safety", callback=health)
    proc = spawn([sys.executable, "-m", "services.safety.main", "--connect", ep, "--listen", "tcp/127.0.0.1:0",
                  "--cell", cell, "--input", "skeleton=feeder/skeleton", "--input", "joint_state=feeder/joint_state",
                  "--heartbeat-s", "0.2", *overrides], name="safety")  # fmt: skip
    key = topics.alive_key(cell, "safety")
    up = wait_until(lambda: key in bus.alive(topics.alive_pattern(cell)) or proc.poll(), 60)
    assert up is True, proc.out() + proc.err()
    return bus, states, health, proc


def flags(msg: SafetyState) -> dict[str, Flag]:
    return {a.arm: a.flag for a in msg.arms}


def wait_for_flags(states: Latest, wait_until, want: Flag, start: int = 0, reason: str | None = None):
    """The first SafetyState after index ``start`` with ``want`` for both arms (and, if given, ``reason``
    in both arms' reasons), or None after 10 s."""

    def ok(msg: SafetyState) -> bool:
        return set(flags(msg).values()) == {want} and (reason is None or all(reason in a.reason for a in msg.arms))

    return wait_until(lambda: next((m for m in states.since(start) if ok(m)), None), 10.0)


def test_both_arms_are_judged_and_malformed_skeletons_are_rejected_and_counted(
    spawn, make_bus, free_port, wait_until, cell_name
):
    # The timer at 5 Hz (it publishes when no frame has for a period), below the 30 Hz skeletons.
    bus, states, health, proc = start_safety(spawn, make_bus, free_port, wait_until, cell_name,
                                             "--set", "required_services=[]", "--set", "rate_hz=5")  # fmt: skip
    feeder = Feeder(bus)
    try:
        go = wait_for_flags(states, wait_until, Flag.GO)
        assert go is not None, [m.arms for m in states.since(0)[-3:]]
        assert [a.arm for a in go.arms] == ["left", "right"] and go.valid_for_s == 0.1
        assert all(a.speed_scale == 1.0 and a.min_distance_m > 1.5 for a in go.arms)
        # Judged at every skeleton frame: a verdict per frame (the 5 Hz timer alone would give a sixth).
        n, sent = len(states), feeder.skeletons_sent
        time.sleep(1.0)
        frames = feeder.skeletons_sent - sent
        assert frames > 0 and len(states) - n >= 0.8 * frames, (len(states) - n, frames)

        # Bytes that are no message, and a skeleton without its hands.
        rejected_before = health.since(0)[-1].rejected
        key = topics.key(cell_name, "feeder", topics.SKELETON)
        bus.session.put(key, b"\x93not a skeleton")
        handless = [SkeletonJoint(name=n, xyz_m=p) for n, p in FAR.items() if "hand" not in n]
        bus.publisher(topics.SKELETON).publish(Skeleton(header=Header(), body_id=1, joints=handless))
        assert wait_until(lambda: health.since(0)[-1].rejected >= rejected_before + 2, 10)
        n = len(states)
        assert wait_for_flags(states, wait_until, Flag.GO, n) is not None  # still going
        assert proc.poll() is None

        # The skeletons stop: STOP, with the reason, while joint states keep coming.
        feeder.skeletons_on.clear()
        stopped = wait_for_flags(states, wait_until, Flag.STOP, len(states), "skeleton stale")
        assert stopped is not None
        assert all(a.speed_scale == 0.0 for a in stopped.arms)
    finally:
        feeder.close()


def test_stop_while_a_required_services_token_is_missing(spawn, make_bus, free_port, wait_until, cell_name):
    bus, states, _, proc = start_safety(spawn, make_bus, free_port, wait_until, cell_name,
                                        "--set", "required_services=[ghost]")  # fmt: skip
    feeder = Feeder(bus)
    try:
        # Once the data flow, the one reason left is the missing token.
        stopped = wait_for_flags(states, wait_until, Flag.STOP, 0, "ghost not alive")
        assert stopped is not None
        assert wait_until(lambda: all(a.reason == "ghost not alive" for a in states.since(0)[-1].arms), 10)
        token = bus.declare_token(topics.alive_key(cell_name, "ghost"))
        assert wait_for_flags(states, wait_until, Flag.GO, len(states)) is not None
        token.undeclare()
        gone = wait_for_flags(states, wait_until, Flag.STOP, len(states), "ghost not alive")
        assert gone is not None
        assert np.isfinite([a.min_distance_m for a in gone.arms]).all() and proc.poll() is None
    finally:
        feeder.close()


def test_in_lockstep_each_tick_is_answered_and_deadlines_run_in_simulated_time(
    spawn, make_bus, free_port, wait_until, cell_name
):
    from proto import Clock, StepDone

    bus, states, _, proc = start_safety(spawn, make_bus, free_port, wait_until, cell_name, "--input",
                                        "clock=feeder/clock", "--set", "required_services=[]")  # fmt: skip
    done = Collector()
    bus.subscribe_stream(topics.STEP_DONE, service="safety", callback=done)
    clock = bus.publisher(topics.CLOCK)
    skeleton = bus.publisher(topics.SKELETON)
    joints = {side: bus.publisher(topics.JOINT_STATE, side) for side in SPEC.arms}
    steps_per_tick, step_ns = 12, 1e9 / 240  # the twin's lockstep: 0.05 s ticks of 240 Hz physics

    def tick(k: int, with_skeleton: bool) -> SafetyState:
        sim_step = k * steps_per_tick
        for side, pub in joints.items():
            arm = SPEC.arms[side]
            pub.publish(JointState(header=Header(sim_step=sim_step), arm=side, names=list(arm.joint_names),
                                   position_rad=list(arm.home_rad), velocity_rad_s=[0.0] * 7))  # fmt: skip
        if with_skeleton:
            frame = [SkeletonJoint(name=n, xyz_m=p) for n, p in FAR.items()]
            skeleton.publish(Skeleton(header=Header(sim_step=sim_step), body_id=1, joints=frame))
        n = len(states)
        clock.publish(Clock(header=Header(sim_step=sim_step), sim_time_ns=int(sim_step * step_ns), step=k,
                            mode="lockstep"))  # fmt: skip
        assert wait_until(lambda: any(isinstance(m, StepDone) and m.step == k for m in done.since(0)), 10), k
        # The verdict the tick led to went out before the answer.
        return next(m for m in reversed(states.since(n)) if m.header.sim_step == sim_step)

    for k in range(4):
        verdict = tick(k, with_skeleton=True)
    assert set(flags(verdict).values()) == {Flag.GO}
    # Simulated time runs on without skeletons (however fast or slow the wall clock): 0.25 s of it is stale.
    for k in range(4, 9):
        verdict = tick(k, with_skeleton=False)
    assert set(flags(verdict).values()) == {Flag.STOP}
    assert all("skeleton stale (0.250 s old" in a.reason for a in verdict.arms)
    # Between ticks simulated time stands still: no verdict is judged again on the wall clock's rate, nor
    # on a skeleton frame (the next tick judges it, when the arms act).
    n = len(states)
    skeleton.publish(Skeleton(header=Header(sim_step=9 * steps_per_tick), body_id=1,
                              joints=[SkeletonJoint(name=j, xyz_m=p) for j, p in FAR.items()]))  # fmt: skip
    time.sleep(0.3)
    assert len(states) == n, f"{len(states) - n} verdicts in 0.3 s with the clock stopped"
    verdict = tick(9, with_skeleton=False)
    assert set(flags(verdict).values()) == {Flag.GO}, "the tick judged the frame taken in before it"
    assert proc.poll() is None
