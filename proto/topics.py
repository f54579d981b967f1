"""Every bus key of the cell, built from names: ``hrc/{cell}/{service}/{stream}[/{instance}]``.

A stream is a named, typed output that any service may publish under its own name; its ``qos`` says
how it travels. ``instance`` separates copies of one stream (the ``left`` and ``right`` arm, one camera
among several). Liveliness tokens live at ``hrc/{cell}/alive/{service}``. Nothing outside this module
spells a key.
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass

from proto.base import Message
from proto.events import CollisionEvent, EStopEvent, ResetEvent
from proto.intent import HandIntent
from proto.perception import DetectedObjects
from proto.planning import IkReply, IkRequest, PathCheckReply, PathCheckRequest, PlanReply, PlanRequest
from proto.robot import ArmStatus, GripperCommand, GripperState, JointCommand, JointState, Trajectory
from proto.safety import SafetyState
from proto.scene import SceneState
from proto.sensors import (
    CameraInfo,
    DepthImage,
    HandKeypoints,
    Image,
    RgbdFrame,
    SegmentationImage,
    Skeleton,
)
from proto.system import Clock, Health, StepDone
from proto.task import GraspPoints, TaskStatus

ROOT = "hrc"
ALIVE = "alive"
RESERVED_SERVICE_NAMES = frozenset({ALIVE, "supervisor"})
NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_\-]*$")


class Qos(enum.Enum):
    """How a stream travels.

    SENSOR: latest value wins; a slow reader sees the newest sample and the publisher never blocks.
    COMMAND: every sample is delivered, in order; the publisher blocks rather than drop one.
    """

    SENSOR = "sensor"
    COMMAND = "command"


@dataclass(frozen=True)
class Stream:
    """A named, typed stream. ``instanced`` streams take an instance name after the stream name."""

    name: str
    type: type[Message]
    qos: Qos
    instanced: bool = False
    doc: str = ""
    latched: bool = False
    """The publisher keeps its newest message and hands it to a subscriber that joins later (and asks for
    history): for what changes seldom or never, such as the fixed scene or a camera's intrinsics."""


def _stream(
    name: str, type_: type[Message], qos: Qos, doc: str, *, instanced: bool = False, latched: bool = False
) -> Stream:
    return Stream(name=name, type=type_, qos=qos, instanced=instanced, doc=doc, latched=latched)


S, C = Qos.SENSOR, Qos.COMMAND
HEALTH = _stream("health", Health, S, "a service's heartbeat, once a period")
CLOCK = _stream("clock", Clock, C, "the cell's clock (the twin owns it)")
RGB = _stream("rgb", Image, S, "colour image, per camera", instanced=True)
DEPTH = _stream("depth", DepthImage, S, "depth image in mm, per camera", instanced=True)
SEGMENTATION = _stream("segmentation", SegmentationImage, S, "instance ids, per camera", instanced=True)
RGBD = _stream("rgbd", RgbdFrame, S, "registered colour and depth, per camera", instanced=True)
CAMERA_INFO = _stream(
    "camera_info", CameraInfo, S, "intrinsics and extrinsics, per camera", instanced=True, latched=True
)
SKELETON = _stream("skeleton", Skeleton, S, "the worker's body joints")
HAND_KEYPOINTS = _stream("hand_keypoints", HandKeypoints, S, "21 hand keypoints, per hand", instanced=True)
OBJECTS = _stream("objects", DetectedObjects, S, "objects detected in a camera frame")
INTENT = _stream("intent", HandIntent, S, "predicted areas, per hand", instanced=True)
SAFETY = _stream("safety", SafetyState, S, "safety verdict and permit for every arm")
JOINT_STATE = _stream("joint_state", JointState, S, "measured joints, per arm", instanced=True)
GRIPPER_STATE = _stream("gripper_state", GripperState, S, "measured gripper, per arm", instanced=True)
JOINT_COMMAND = _stream("joint_command", JointCommand, C, "joint set points, per arm", instanced=True)
GRIPPER_COMMAND = _stream("gripper_command", GripperCommand, C, "gripper set point, per arm", instanced=True)
TRAJECTORY = _stream("trajectory", Trajectory, C, "a planned trajectory to execute, per arm", instanced=True)
ARM_STATUS = _stream("arm_status", ArmStatus, S, "execution of the trajectory, per arm", instanced=True)
GRASP_POINTS = _stream("grasp_points", GraspPoints, C, "grasp points for an object")
TASK_STATUS = _stream("task_status", TaskStatus, S, "the control strategy's state")
COLLISION = _stream("collision", CollisionEvent, C, "worker-robot contacts")
ESTOP = _stream("estop", EStopEvent, C, "emergency stop engaged or released")
RESET = _stream("reset", ResetEvent, C, "the reset button")
STEP_DONE = _stream("step_done", StepDone, C, "a service has handled a lockstep step")
SCENE = _stream(
    "scene", SceneState, S, "the cell's bodies as shapes: instance static or moving", instanced=True, latched=True
)
del S, C

STREAMS: dict[str, Stream] = {s.name: s for s in globals().values() if isinstance(s, Stream)}


@dataclass(frozen=True)
class Query:
    """A named request-reply endpoint: the service answers a ``request`` with a ``reply`` at
    ``hrc/{cell}/{service}/{name}`` (``Bus.serve`` and ``Bus.request``; build the key with ``key``)."""

    name: str
    request: type[Message]
    reply: type[Message]
    doc: str = ""


IK = Query("ik", IkRequest, IkReply, "the planner: joint values for an end-effector target")
PLAN = Query("plan", PlanRequest, PlanReply, "the planner: a collision-free timed motion of one arm")
CHECK = Query("check", PathCheckRequest, PathCheckReply, "the planner: whether an arm's path keeps clear of obstacles")
QUERIES: dict[str, Query] = {q.name: q for q in (IK, PLAN, CHECK)}


def check_name(name: str, what: str = "name") -> str:
    """Return ``name`` if it is a valid key chunk (lower case, digits, ``_`` and ``-``), else raise."""
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise ValueError(f"{what} {name!r} must match {NAME_RE.pattern}")
    return name


def key(cell: str, service: str, stream: Stream | Query | str, instance: str | None = None) -> str:
    """The key of one stream (or query) of one service: ``hrc/{cell}/{service}/{stream}[/{instance}]``."""
    name = stream.name if isinstance(stream, (Stream, Query)) else stream
    check_name(cell, "cell")
    check_name(service, "service")
    if service == ALIVE:
        raise ValueError(f"{ALIVE!r} is not a service name: its keys hold liveliness tokens")
    check_name(name, "stream")
    parts = [ROOT, cell, service, name]
    if instance is not None:
        parts.append(check_name(instance, "instance"))
    return "/".join(parts)


def stream_pattern(cell: str, service: str | None, stream: Stream | str) -> str:
    """A key expression for every instance of a stream, from one service or (None) from any."""
    name = stream.name if isinstance(stream, Stream) else stream
    check_name(cell, "cell")
    check_name(name, "stream")
    who = "*" if service is None else check_name(service, "service")
    return f"{ROOT}/{cell}/{who}/{name}/**"


def alive_key(cell: str, service: str) -> str:
    """The liveliness token key of a service."""
    return f"{ROOT}/{check_name(cell, 'cell')}/{ALIVE}/{check_name(service, 'service')}"


def alive_pattern(cell: str | None = None) -> str:
    """Every liveliness token of a cell, or (None) of every cell."""
    return f"{ROOT}/{'*' if cell is None else check_name(cell, 'cell')}/{ALIVE}/*"


def cell_pattern(cell: str | None = None) -> str:
    """Every key of a cell, or (None) of every cell."""
    return f"{ROOT}/{'*' if cell is None else check_name(cell, 'cell')}/**"


@dataclass(frozen=True)
class ParsedKey:
    cell: str
    service: str
    stream: str
    instance: str | None = None


def parse_key(k: str) -> ParsedKey | None:
    """Split a stream key into its names, or None if it is not one of the cell's stream keys."""
    parts = str(k).split("/")
    if len(parts) not in (4, 5) or parts[0] != ROOT or parts[2] == ALIVE:
        return None
    if not all(NAME_RE.match(p) for p in parts[1:]):
        return None
    return ParsedKey(parts[1], parts[2], parts[3], parts[4] if len(parts) == 5 else None)


def parse_alive_key(k: str) -> tuple[str, str] | None:
    """(cell, service) of a liveliness key, or None."""
    parts = str(k).split("/")
    if len(parts) != 4 or parts[0] != ROOT or parts[2] != ALIVE:
        return None
    if not (NAME_RE.match(parts[1]) and NAME_RE.match(parts[3])):
        return None
    return parts[1], parts[3]
