"""hrcell's wire protocol: every message of the cell, its schema name, its encoding, and every bus key.

Messages are msgspec structs encoded as MessagePack maps. Each top-level message carries its versioned
schema name in the field ``schema`` (for example ``hrc/intent/v1/HandIntent``), so plain ``msgpack``
decodes the same bytes into a dict and a receiver can tell one message type from another.

Conventions: SI units (m, rad, s, N), right-handed frames with z up, timestamps in integer nanoseconds
since the Unix epoch (``*_time_ns``), and units spelled in field names wherever a bare name is ambiguous.
"""

from proto.base import DecodeError, Message, decode, decode_any, encode, registry, schema_of
from proto.common import Header, Pose
from proto.events import CollisionEvent, EStopEvent, ResetEvent
from proto.intent import HandIntent
from proto.perception import DetectedObject, DetectedObjects
from proto.planning import (
    IkMode,
    IkReply,
    IkRequest,
    PathCheckReply,
    PathCheckRequest,
    PlanFailure,
    PlanKind,
    PlanReply,
    PlanRequest,
    PlanSegment,
)
from proto.robot import (
    ArmStatus,
    ExecutionState,
    GripperCommand,
    GripperState,
    JointCommand,
    JointState,
    Trajectory,
    TrajectoryPoint,
)
from proto.safety import ArmSafety, Flag, SafetyLevel, SafetyState
from proto.scene import SceneState, Shape, ShapeKind
from proto.sensors import (
    CameraInfo,
    DepthImage,
    HandKeypoints,
    Image,
    Keypoint,
    RgbdFrame,
    SegmentationImage,
    SegmentLabel,
    Skeleton,
    SkeletonJoint,
)
from proto.system import Clock, Health, LifecycleState, StepDone
from proto.task import ArmTask, GraspPoint, GraspPoints, TaskStatus

__all__ = [
    "ArmSafety",
    "ArmStatus",
    "ExecutionState",
    "ArmTask",
    "CameraInfo",
    "Clock",
    "CollisionEvent",
    "DecodeError",
    "DepthImage",
    "DetectedObject",
    "DetectedObjects",
    "EStopEvent",
    "Flag",
    "GraspPoint",
    "GraspPoints",
    "GripperCommand",
    "GripperState",
    "HandIntent",
    "HandKeypoints",
    "Header",
    "Health",
    "IkMode",
    "IkReply",
    "IkRequest",
    "Image",
    "JointCommand",
    "JointState",
    "Keypoint",
    "LifecycleState",
    "Message",
    "PathCheckReply",
    "PathCheckRequest",
    "PlanFailure",
    "PlanKind",
    "PlanReply",
    "PlanRequest",
    "PlanSegment",
    "Pose",
    "ResetEvent",
    "RgbdFrame",
    "SafetyLevel",
    "SafetyState",
    "SceneState",
    "SegmentationImage",
    "SegmentLabel",
    "Shape",
    "ShapeKind",
    "Skeleton",
    "StepDone",
    "SkeletonJoint",
    "TaskStatus",
    "Trajectory",
    "TrajectoryPoint",
    "decode",
    "decode_any",
    "encode",
    "registry",
    "schema_of",
]
