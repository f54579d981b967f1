"""Queries to the planner: inverse kinematics and motion plans for one arm, and their answers.

Targets are in ``header.frame_id``: ``"world"`` (the cell's world frame, the default) or ``"base"`` (the
robot's base frame). Joint values are in the arm's joint order (the reply's ``joint_names``). A failure
is an answer with ``success`` false, a ``failure`` kind and a ``reason``; it is never an error reply.
"""

from __future__ import annotations

import enum

import msgspec

from proto.base import Message
from proto.common import Header, Pose, Vec3
from proto.robot import Trajectory
from proto.scene import Shape

#: The orientation whose z axis points straight down (a half turn about x), xyzw: a top-down approach.
DOWN_XYZW = (1.0, 0.0, 0.0, 0.0)


class IkMode(enum.StrEnum):
    """What of a target pose the end effector must reach."""

    POSE = "pose"  # position and orientation
    POSITION = "position"  # position only
    POSITION_APPROACH = "position_approach"  # position, and the gripper's approach axis along the target's z axis


class PlanKind(enum.StrEnum):
    JOINT = "joint"  # to ``goal_rad``
    POSE = "pose"  # to an end-effector target (IK, then a collision-free path)
    PICK = "pick"  # above ``target``, straight down to it, and straight back up (also a place)
    LINE = "line"  # the end effector in a straight line by ``line_offset_m``, its orientation held
    HOME = "home"  # to the arm's home configuration


class PlanFailure(enum.StrEnum):
    NONE = ""
    INVALID_REQUEST = "invalid_request"  # an unknown arm or planner, values of the wrong size, no state to start from
    UNREACHABLE = "unreachable"  # IK found no configuration that reaches the target
    START_IN_COLLISION = "start_in_collision"
    GOAL_IN_COLLISION = "goal_in_collision"  # every IK solution, or the joint goal, is in collision
    NO_PATH = "no_path"  # no collision-free path within the time budget
    APPROACH_BLOCKED = "approach_blocked"  # the straight approach or retreat is in collision or not continuous


class IkRequest(Message, tag="hrc/planning/v1/IkRequest"):
    """Joint values that put ``arm``'s end effector at ``target`` (in ``header.frame_id``).

    ``seed_rad`` starts the search (empty: the arm's latest joint state, else its home). With
    ``check_collisions`` a solution must also be free of the robot itself, the bench and ``obstacles``
    (world shapes: box, sphere, capsule), the other arm at its latest joint state (else at its home).
    """

    header: Header
    arm: str
    target: Pose
    mode: IkMode = IkMode.POSE
    seed_rad: list[float] = []
    position_tolerance_m: float = 0.001
    orientation_tolerance_rad: float = 0.01
    check_collisions: bool = True
    obstacles: list[Shape] = []


class IkReply(Message, tag="hrc/planning/v1/IkReply"):
    """The configuration found (``success``), or the closest one and the reason."""

    header: Header
    arm: str
    success: bool
    failure: PlanFailure = PlanFailure.NONE
    reason: str = ""
    joint_names: list[str] = []
    position_rad: list[float] = []
    position_error_m: float = 0.0
    orientation_error_rad: float = 0.0
    iterations: int = 0
    attempts: int = 0
    solve_time_s: float = 0.0


class PlanRequest(Message, tag="hrc/planning/v1/PlanRequest"):
    """A motion of ``arm`` of the given ``kind``, free of collisions with the robot itself, the bench,
    ``obstacles`` (world shapes: box, sphere, capsule) and the other arm.

    ``start_rad`` empty: from the arm's latest joint state. The other arm is held at ``other_arm_rad``
    (empty: its latest joint state), or, when ``other_arm_path_rad`` is given, swept along that path (its
    planned motion). ``target`` is the end-effector target of ``pose`` and ``pick`` (in
    ``header.frame_id``); ``mode`` says what of it counts (default: position and a top-down approach
    axis, the z axis of ``target``'s orientation). A pick goes to ``approach_distance_m`` back along the
    approach axis from ``target``, straight to it, and straight back ``retreat_distance_m``. A line
    moves the end effector from the start by ``line_offset_m`` (world axes; the base's with frame
    ``base``) in a straight line, its orientation held. ``planner`` empty and ``time_budget_s`` 0 take the planner service's defaults; ``speed_scale``
    (0, 1] scales the joint speed limits (and the acceleration limits by its square).
    ``obstacle_clearance_m`` is kept from ``obstacles`` beyond the planner's margin (a person: the margin
    of a bench is too close) along the way; a goal may lie within it (the margin still holds there),
    and near the start and the goal, as the margin is, it is relaxed to no contact, so that an arm
    already that close can move away and one sent next to a person can get there.
    """

    header: Header
    arm: str
    kind: PlanKind = PlanKind.JOINT
    start_rad: list[float] = []
    goal_rad: list[float] = []
    target: Pose = Pose(orientation_xyzw=DOWN_XYZW)
    mode: IkMode = IkMode.POSITION_APPROACH
    approach_distance_m: float = 0.10
    retreat_distance_m: float = 0.10
    line_offset_m: Vec3 = (0.0, 0.0, 0.0)
    planner: str = ""
    time_budget_s: float = 0.0
    speed_scale: float = 1.0
    obstacles: list[Shape] = []
    obstacle_clearance_m: float = 0.0
    other_arm_rad: list[float] = []
    other_arm_path_rad: list[list[float]] = []


class PlanSegment(msgspec.Struct, kw_only=True):
    """One part of a plan, executed in order: ``move`` (collision-free, to a goal or a pre-grasp),
    ``descend`` (straight to the grasp), ``retreat`` (straight back from it) or ``line``; each starts and
    ends at rest, so that the gripper can act between two of them."""

    name: str
    trajectory: Trajectory


class PlanReply(Message, tag="hrc/planning/v1/PlanReply"):
    """The planned motion (``success``), or why there is none.

    Times: ``planning_time_s`` is the whole query, ``ik_time_s`` its inverse kinematics, ``search_time_s``
    the collision-free path search; ``duration_s`` is the time the segments take to execute.
    ``path_length_rad`` is the joint-space length of all segments together.
    """

    header: Header
    arm: str
    kind: PlanKind
    success: bool
    failure: PlanFailure = PlanFailure.NONE
    reason: str = ""
    joint_names: list[str] = []
    segments: list[PlanSegment] = []
    goal_rad: list[float] = []
    planner: str = ""
    path_length_rad: float = 0.0
    duration_s: float = 0.0
    planning_time_s: float = 0.0
    ik_time_s: float = 0.0
    search_time_s: float = 0.0
    collision_checks: int = 0


class PathCheckRequest(Message, tag="hrc/planning/v1/PathCheckRequest"):
    """Whether ``arm`` moving along ``path_rad`` (configurations in order, piecewise linear between them,
    rad; a running trajectory's next stretch) keeps clear of ``obstacles`` (world shapes: a person).

    Only the obstacles are checked, each kept ``collision_margin_m`` (the planner's) plus
    ``obstacle_clearance_m`` away from the arm's links: the path was planned free of the robot itself,
    the bench and the other arm, and the obstacles have moved since.
    """

    header: Header
    arm: str
    path_rad: list[list[float]] = []
    obstacles: list[Shape] = []
    obstacle_clearance_m: float = 0.0


class PathCheckReply(Message, tag="hrc/planning/v1/PathCheckReply"):
    """``clear``, or where the path first comes too near an obstacle: ``blocked_index`` is the index in
    ``path_rad`` of the configuration (or the start of the segment) where it does, ``contacts`` the pairs
    there (``link / obstacle:NAME``). ``success`` false: the request could not be acted on (``reason``)."""

    header: Header
    arm: str
    success: bool
    failure: PlanFailure = PlanFailure.NONE
    reason: str = ""
    clear: bool = True
    blocked_index: int = -1
    contacts: list[str] = []
    collision_checks: int = 0
    check_time_s: float = 0.0
