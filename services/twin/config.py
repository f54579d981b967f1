"""Config and ports of the twin service."""

from __future__ import annotations

from dataclasses import dataclass, field

from common.ports import Input, Ports
from proto import topics
from twin.camera_config import CameraConfig


@dataclass
class Config:
    scene: str = "picking-v1"
    """Scene uid (``twin.scenes``): picking-v1 or shoe-v1."""
    robot: str = "baxter"
    """Robot uid (``twin.robots``): baxter or yumi."""
    seed: int = 0
    """Seed of the scene (object placement), the worker and the sensor noise."""
    participant_seed: int = 1
    """Which simulated participant works at the bench (``twin.worker.population``)."""
    worker: bool = True
    """Whether the simulated worker is in the cell."""
    worker_withdraws: bool = True
    """Whether the worker draws back when the robot touches it (``twin.worker.Worker.touched``): the hand
    reaching for an apple on the touched side gives the reach up after the participant's reaction time
    and returns to rest. Off: the worker's hands go on through the contact as scripted (the cell's
    behaviour up to the experiments of seeds 11-15)."""
    worker_waits_for: list[str] = field(default_factory=list)
    """Services (deploy file names) whose liveliness tokens the worker waits for before starting work:
    the experiment's start signal, given when the robot side is up (HIP §IV: worker and robot start
    together). The worker stands at the bench until then; its start is a ``reset`` event with reason
    ``start``. Empty: the worker starts at once."""
    mode: str = "realtime"
    """realtime: follow the wall clock. lockstep: advance one ``lockstep_period_s`` at a time, each time
    every service in ``lockstep_services`` has answered the clock's step (as fast as they answer)."""
    lockstep_services: list[str] = field(default_factory=list)
    """In lockstep mode, the services (deploy file names) whose ``step_done`` the twin waits for."""
    lockstep_period_s: float = 0.05
    """Simulated time between two lockstep clock ticks."""
    lockstep_warn_s: float = 5.0
    """In lockstep mode, say which services have not answered when a step waits this long."""
    physics_hz: float = 240.0
    """Physics steps a simulated second."""
    joint_state_hz: float = 0.0
    """Rate of joint states, Hz; 0: the robot's own (Baxter 100 Hz, YuMi 250 Hz), at most one per physics
    step."""
    gripper_state_hz: float = 25.0
    """Rate of gripper states, Hz (0: with every joint state). A gripper opens or closes in tenths of a
    second and the task reads it after a settle time; at the joint states' rate the grippers' states were
    a third of the twin's messages."""
    skeleton_hz: float = 30.0
    """Rate of the body-tracking stream (the Kinect V2 SDK's 30 Hz)."""
    scene_hz: float = 10.0
    """Rate of the ``scene/moving`` shapes for viewers (0: none)."""
    render: bool = True
    """Render the camera when a renderer exists; without one the twin says so and runs physics only."""
    render_niceness: int = 10
    """The ``nice`` value (0-19) of the renderer's threads (Linux): higher, the camera renders in what CPU
    the physics and the cell's services leave; 0, it competes with them as an equal."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """The RGB-D camera."""

    def __post_init__(self) -> None:
        if not 0 <= self.render_niceness <= 19:
            raise ValueError(f"render_niceness must be 0 to 19 (a Linux nice value), got {self.render_niceness}")


PORTS = Ports(
    inputs={
        "joint_command": Input(topics.JOINT_COMMAND, required=False, doc="joint set points per arm"),
        "gripper_command": Input(topics.GRIPPER_COMMAND, required=False, doc="gripper set points per arm"),
        "step_done": Input(topics.STEP_DONE, required=False, doc="lockstep answers of the services"),
    },
    outputs=(
        topics.CLOCK,
        topics.RGB,
        topics.DEPTH,
        topics.SEGMENTATION,
        topics.CAMERA_INFO,
        topics.SKELETON,
        topics.HAND_KEYPOINTS,
        topics.JOINT_STATE,
        topics.GRIPPER_STATE,
        topics.COLLISION,
        topics.RESET,
        topics.SCENE,
    ),
)
