"""Arm hardware messages: joint states and commands, gripper, trajectories."""

from __future__ import annotations

import enum

import msgspec

from proto.base import Message
from proto.common import Header


class JointState(Message, tag="hrc/robot/v1/JointState"):
    """Measured state of one arm's revolute joints, in the order of ``names``."""

    header: Header
    arm: str
    names: list[str] = []
    position_rad: list[float] = []
    velocity_rad_s: list[float] = []
    effort_nm: list[float] = []


class CommandMode(enum.StrEnum):
    POSITION = "position"
    VELOCITY = "velocity"


class JointCommand(Message, tag="hrc/robot/v1/JointCommand"):
    """A set point for one arm's joints: positions (``mode`` position) or velocities (velocity).

    In position mode ``velocity_rad_s`` may carry the trajectory's velocity at that point, which the
    controller feeds forward; empty means zero.
    """

    header: Header
    arm: str
    names: list[str] = []
    mode: CommandMode = CommandMode.POSITION
    position_rad: list[float] = []
    velocity_rad_s: list[float] = []


class GripperCommand(Message, tag="hrc/robot/v1/GripperCommand"):
    """Open or close one arm's gripper to ``width_m`` between the fingers, pushing at most ``force_n``."""

    header: Header
    arm: str
    width_m: float
    force_n: float = 20.0


class GripperState(Message, tag="hrc/robot/v1/GripperState"):
    """Measured finger opening and grip force; ``holding`` when closed on an object."""

    header: Header
    arm: str
    width_m: float
    force_n: float = 0.0
    holding: bool = False


class TrajectoryPoint(msgspec.Struct, kw_only=True, array_like=True):
    """One sample of a joint trajectory, ``time_from_start_s`` after its start."""

    time_from_start_s: float
    position_rad: list[float]
    velocity_rad_s: list[float]
    acceleration_rad_s2: list[float]


class Trajectory(Message, tag="hrc/robot/v1/Trajectory"):
    """A time-parameterised joint path for one arm, in the joint order of ``joint_names``."""

    header: Header
    arm: str
    joint_names: list[str] = []
    points: list[TrajectoryPoint] = []
    planner: str = ""
    tool_path_m: list[tuple[float, float, float]] = []
    """The tool frame's position (world frame, m) at each of ``points``, where the planner computed it
    (for viewers: the recorder draws it as the arm's planned path); empty otherwise."""

    @property
    def duration_s(self) -> float:
        return self.points[-1].time_from_start_s if self.points else 0.0


class ExecutionState(enum.StrEnum):
    """What an arm is doing with its trajectory."""

    IDLE = "idle"  # no trajectory: holding where it is
    MOVING = "moving"  # following the trajectory at ``speed_scale`` of its timing
    PAUSED = "paused"  # the trajectory is held part-way (safety STOP or speed 0); it continues when allowed
    HELD = "held"  # no valid safety permit, or the emergency stop: holding, and not moving until both allow
    DONE = "done"  # the trajectory reached its end
    ABORTED = "aborted"  # refused or cancelled (``reason`` says why)


class ArmStatus(Message, tag="hrc/robot/v1/ArmStatus"):
    """The arm service's execution of one arm's trajectory, once a control period.

    ``trajectory_seq`` and ``trajectory_source`` name the trajectory (its header's ``seq`` and ``source``);
    ``progress_s`` is how far along its timing the arm is (0 .. ``duration_s``), which advances at
    ``speed_scale`` seconds a second: the trajectory slows, stops and continues on its own path.
    """

    header: Header
    arm: str
    state: ExecutionState = ExecutionState.IDLE
    trajectory_seq: int = 0
    trajectory_source: str = ""
    progress_s: float = 0.0
    duration_s: float = 0.0
    speed_scale: float = 0.0
    permit: bool = False
    estop: bool = False
    reason: str = ""
