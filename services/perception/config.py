"""Config and ports of the perception service."""

from __future__ import annotations

from dataclasses import dataclass, field

from common.ports import Input, Ports
from proto import topics
from services.perception.classical import ClassicalConfig
from services.perception.learned import CLASSES, LearnedConfig


@dataclass
class Config:
    detector: str = "oracle"
    """``oracle``: the twin's ground truth with a calibrated noise model (``core.OracleDetector``; needs
    the ``scene`` input); ``classical``: apples, shoe soles and task boxes found in the RGB-D frames by
    what rises above the bench top (``classical.ClassicalDetector``; needs ``rgb``, ``depth`` and
    ``camera_info``); ``learned``: the
    objects a small network trained on twin renders finds in the RGB-D frames (``learned.LearnedDetector``;
    needs the same inputs as ``classical``)."""
    layout: str = "picking-v1"
    """The cell's layout (``common.layout``): where the bench top is, for the classical and learned detectors."""
    classical: ClassicalConfig = field(default_factory=ClassicalConfig)
    """The classical detector's settings."""
    learned: LearnedConfig = field(default_factory=LearnedConfig)
    """The learned detector's settings (its model folder among them)."""
    camera_id: str = "kinect"
    """The camera whose frames (and intrinsics) the detections refer to."""
    classes: list[str] = None  # type: ignore[assignment]
    """Object classes to report, whichever detector finds them (default: every class of
    ``learned.CLASSES``: apple, shoe_sole, box)."""
    centroid_sigma_m: float = 0.004
    """Oracle: standard deviation of the centroid error, per axis, m."""
    miss_rate: float = 0.02
    """Oracle: probability that a visible object is not reported in a frame."""
    min_confidence: float = 0.5
    """Detections below this confidence are not published."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.classes is None:
            self.classes = list(CLASSES)
        if self.detector not in DETECTORS:
            raise ValueError(f"detector {self.detector!r}: the detectors are {', '.join(DETECTORS)}")
        if self.centroid_sigma_m < 0 or not 0 <= self.miss_rate < 1:
            raise ValueError("centroid_sigma_m must be >= 0 and miss_rate in [0, 1)")


DETECTORS = ("oracle", "classical", "learned")
NEEDS = {"oracle": ("scene",), "classical": ("rgb", "depth", "camera_info"), "learned": ("rgb", "depth", "camera_info")}
"""The inputs each detector must have wired."""

PORTS = Ports(
    inputs={
        "scene": Input(topics.SCENE, required=False, doc="oracle: the twin's bodies (its scene/moving shapes)"),
        "camera_info": Input(topics.CAMERA_INFO, required=False, doc="intrinsics and pose of the camera"),
        "rgb": Input(topics.RGB, required=False, doc="classical and learned: the colour images"),
        "depth": Input(topics.DEPTH, required=False, doc="classical and learned: the registered depth images"),
    },
    outputs=(topics.OBJECTS,),
)
