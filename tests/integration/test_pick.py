"""The robot side end to end over the bus: the task, the planner, the arm and the oracle perception make
the twin's Baxter pick an apple into its buffer (no worker; a stand-in safety service grants GO permits,
since safety itself is tested in test_safety_service.py)."""

from __future__ import annotations

import sys
import threading
import time

import numpy as np
import pytest

import proto
from common.layout import PICKING_V1
from proto import ArmSafety, Flag, Header, SafetyState, topics


def _services(mode: str) -> list[dict]:
    lockstep = {"mode": "lockstep", "lockstep_services": ["arm", "task"]} if mode == "lockstep" else {}
    return [
        {"name": "twin", "module": "services.twin", "restart": {"policy": "never"},
         "inputs": {"joint_command": "arm/joint_command", "gripper_command": "arm/gripper_command",
                    "step_done": "*/step_done"},
         "config": {"render": False, "worker": False, "robot": "baxter", **lockstep}},
        {"name": "perception", "module": "services.perception", "restart": {"policy": "never"},
         "inputs": {"scene": "twin/scene/moving"}},
        {"name": "planner", "module": "services.planner", "restart": {"policy": "never"},
         "inputs": {"joint_state": "twin/joint_state"}, "config": {"robot": "baxter"}},
        {"name": "arm", "module": "services.arm", "restart": {"policy": "never"},
         "inputs": {"safety": "*/safety", "trajectory": "task/trajectory", "gripper": "task/gripper_command",
                    "joint_state": "twin/joint_state", "gripper_state": "twin/gripper_state", "clock": "twin/clock"},
         "config": {"robot": "baxter"}},
        {"name": "task", "module": "services.task", "restart": {"policy": "never"},
         "inputs": {"objects": "perception/objects", "arm_status": "arm/arm_status",
                    "gripper_state": "twin/gripper_state", "joint_state": "twin/joint_state", "clock": "twin/clock"},
         "config": {"strategy": "detection", "robot": "baxter"}},
    ]  # fmt: skip


def _watch(bus) -> tuple[list, list, dict[str, list[int]]]:
    """The task's statuses, the twin's moving scene, and each arm's phases in the order they came."""
    statuses, scenes, phases = [], [], {"left": [], "right": []}

    def on_status(key, msg: proto.TaskStatus):
        statuses.append(msg)
        for a in msg.arms:
            if not phases[a.arm] or phases[a.arm][-1] != a.phase:
                phases[a.arm].append(a.phase)

    bus.subscribe(bus.key(topics.TASK_STATUS, service="task"), proto.TaskStatus, qos=topics.Qos.COMMAND, callback=on_status)
    bus.subscribe(bus.key(topics.SCENE, "moving", service="twin"), proto.SceneState, qos=topics.Qos.SENSOR,
                  callback=lambda k, m: scenes.append(m))  # fmt: skip
    return statuses, scenes, phases


def _granting(bus) -> threading.Event:
    """GO permits for both arms every 20 ms until the returned event is set."""
    permits = bus.publisher(topics.SAFETY)
    quit_ = threading.Event()

    def grant():
        while not quit_.wait(0.02):
            permits.publish(SafetyState(header=Header(), valid_for_s=0.1, arms=[
                ArmSafety(arm=a, min_distance_m=2.0, flag=Flag.GO, speed_scale=1.0) for a in ("left", "right")]))  # fmt: skip

    threading.Thread(target=grant, daemon=True).start()
    return quit_


def _pick_problem(statuses, scenes, phases, timeout_s: float = 150.0) -> str:
    """Waits for a pick and checks it: every phase in order, and the apple at rest in the arm's buffer.
    Returns what is wrong, or "" when nothing is."""
    deadline = time.monotonic() + timeout_s
    done = None
    while time.monotonic() < deadline and done is None:
        time.sleep(0.5)
        done = next((a for m in statuses[-3:] for a in m.arms if a.picks_done >= 1), None)
    if done is None:
        return f"no pick completed; phases {phases}"
    time.sleep(1.0)  # the released apple settles
    # The cycle went through every phase of a pick, in order.
    seq = phases[done.arm]
    if [p for p in seq if p <= 5][:6] != [0, 1, 2, 3, 4, 5] or done.buffer_count < 1:
        return f"the {done.arm} arm's phases {seq}, buffer {done.buffer_count}"
    # And the twin agrees: an apple rests in one of that arm's buffer places.
    places = np.asarray(PICKING_V1.robot_buffers[done.arm], float)
    apples = [np.asarray(s.pose.position_m) for s in scenes[-1].shapes if s.group == "objects"]
    in_buffer = [p for p in apples if np.min(np.linalg.norm(places[:, :2] - p[:2], axis=1)) < 0.045 and p[2] < PICKING_V1.table_height_m + 0.06]
    return "" if in_buffer else f"no apple in the {done.arm} buffer: {[tuple(np.round(p, 3)) for p in apples]}"


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_baxter_picks_an_apple_into_its_buffer(cell_file, supervise, cell_bus, mode):
    """In real time, and in lockstep (where the arm and the task run on the twin's clock)."""
    cf = cell_file(_services(mode))
    supervise(cf)
    bus = cell_bus(cf.cell, cf.endpoint)
    statuses, scenes, phases = _watch(bus)
    quit_ = _granting(bus)
    try:
        problem = _pick_problem(statuses, scenes, phases)
    finally:
        quit_.set()
    assert problem == "", problem


def test_a_planner_that_joins_late_costs_the_task_no_apple(cell_file, supervise, cell_bus, spawn):
    """The planner joins a lockstep cell after the task has asked it for motions many times over (services
    start in any order, and a crashed one is restarted): the apples are still there to pick. The task once
    took each unanswered request for a failed plan, gave every apple up after three, and left both arms at
    home for good (a clean-clone CI run, its planner slow to import, showed it)."""
    services = _services("lockstep")
    planner = next(s for s in services if s["name"] == "planner")
    cf = cell_file([s for s in services if s is not planner])
    late = cell_file(services, cell=cf.cell, name="with-planner.yaml")
    supervise(cf)
    bus = cell_bus(cf.cell, cf.endpoint)
    statuses, scenes, phases = _watch(bus)
    quit_ = _granting(bus)
    try:
        # Simulated seconds at 10 decisions a second: many more asks than 3 for each of the 10 apples.
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not (statuses and statuses[-1].run_time_s > 6.0):
            time.sleep(0.2)
        assert statuses and statuses[-1].run_time_s > 6.0, "the lockstep cell did not run without a planner"
        assert statuses[-1].objects_remaining > 0 and phases == {"left": [6], "right": [6]}, phases
        spawn([sys.executable, "-m", "services.planner.main", "--deploy", late.path, "--name", "planner",
               "--connect", cf.endpoint], name="planner")  # fmt: skip
        problem = _pick_problem(statuses, scenes, phases)
    finally:
        quit_.set()
    assert problem == "", problem
