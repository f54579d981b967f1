"""Grasp physics of the twin: Baxter's right gripper (half-round tips, upright rods) picks an apple with the
gripper's point beside the apple's centre across the fingers, as the task's cycle does (above it, down,
close, up), the planner planning and the arm's executor timing the motions at the lockstep's 20 Hz."""

from __future__ import annotations

import numpy as np
import pytest

import proto
from proto import Header, PlanKind, PlanRequest, Pose
from proto.planning import DOWN_XYZW
from services.arm.core import Executor
from services.planner.config import Config as PlannerConfig
from services.planner.core import Planner
from services.task.motion import join_segments
from services.twin.config import Config
from services.twin.core import TwinCore

ARM = "right"
APPLE = 4  # seed 0: in area C, within the right arm's reach
CONTROL_HZ = 20.0


@pytest.fixture(scope="module")
def planner() -> Planner:
    return Planner(PlannerConfig(robot="baxter"))


def _move(core: TwinCore, planner: Planner, ex: Executor, req: PlanRequest | None, hold_s: float = 0.0) -> None:
    """Execute the plan of ``req`` (then hold ``hold_s``), a set point every 1 / CONTROL_HZ."""
    arm = core.arms[ARM]
    if req is not None:
        reply = planner.plan(req)
        assert reply.success, reply.reason
        ex.load(join_segments(reply), np.asarray(core.cell.articulation.get_qpos(), float)[arm.index])
    per = round(core.config.physics_hz / CONTROL_HZ)
    held = 0.0
    while ex.state == proto.ExecutionState.MOVING or held < hold_s:
        if ex.state != proto.ExecutionState.MOVING:
            held += per * core.dt_s
        q = np.asarray(core.cell.articulation.get_qpos(), float)[arm.index]
        sp = ex.step(per * core.dt_s, 1.0, estop=False, measured_rad=q)
        arm.command(proto.JointCommand(header=Header(), arm=ARM, position_rad=sp.position_rad.tolist(),
                                       velocity_rad_s=sp.velocity_rad_s.tolist()))  # fmt: skip
        for _ in range(per):
            core.step()
    for a in core.arms.values():
        planner.update_joint_state(a.joint_state(Header()))


def _pick(planner: Planner, across_m: float, patch_m: float | None) -> tuple[bool, float]:
    """Whether the apple came up, and how far it went down the fingers in the retreat (m), the gripper's
    point ``across_m`` beside its centre across the fingers; ``patch_m``: the fingers' contact patch
    (None: the spec's)."""
    core = TwinCore(Config(robot="baxter", worker=False, render=False, mode="lockstep", seed=0))
    if patch_m is not None:
        for link in core.cell.articulation.links:
            if "finger" in link.name:
                for shape in link.get_collision_shapes():
                    shape.set_min_patch_radius(patch_m)
    for a in core.arms.values():
        planner.update_joint_state(a.joint_state(Header()))
    ex = Executor(list(core.arms[ARM].arm.joint_names))
    apple = core.cell.objects[APPLE].entity
    ee = core.cell.articulation.find_link_by_name(core.cell.robot.arms[ARM].ee_link).entity
    centre = np.asarray(apple.pose.p, float)
    above = Pose(position_m=tuple(centre + [0.0, 0.0, 0.12]), orientation_xyzw=DOWN_XYZW)
    _move(core, planner, ex, PlanRequest(header=Header(), arm=ARM, kind=PlanKind.POSE, target=above))
    across = ee.pose.to_transformation_matrix()[:3, 0]  # the gripper's x: across the fingers (they close along y)
    grasp = centre + across_m * across
    down = tuple(float(v) for v in grasp - np.asarray(ee.pose.p, float))
    _move(core, planner, ex, PlanRequest(header=Header(), arm=ARM, kind=PlanKind.LINE, line_offset_m=down))
    beside = float(across @ (np.asarray(ee.pose.p, float) - np.asarray(apple.pose.p, float)))
    assert beside == pytest.approx(across_m, abs=1.5e-3)
    below = float(ee.pose.p[2] - apple.pose.p[2])
    core.command(proto.GripperCommand(header=Header(), arm=ARM, width_m=0.0, force_n=20.0))
    _move(core, planner, ex, None, hold_s=0.6)
    _move(core, planner, ex, PlanRequest(header=Header(), arm=ARM, kind=PlanKind.LINE, line_offset_m=(0.0, 0.0, 0.12)))
    slid = float(ee.pose.p[2] - apple.pose.p[2]) - below
    return core.arms[ARM].gripper_state(Header()).holding and apple.pose.p[2] > centre[2] + 0.1, slid


def test_an_apple_grasped_3_mm_off_its_centre_comes_up_without_rolling_down_the_fingers(planner):
    held, slid = _pick(planner, 0.003, None)
    assert held and slid < 0.002, slid


def test_without_the_contact_patch_it_rolls_down_the_fingertips(planner):
    """What ``RobotSpec.finger_patch_radius_m`` is for: point contacts let the apple spin about them."""
    held, slid = _pick(planner, 0.003, 0.0)
    assert not held or slid > 0.004, slid
