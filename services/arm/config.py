"""Config and ports of the arm service."""

from __future__ import annotations

from dataclasses import dataclass, field

from common.ports import Input, Ports
from proto import topics


@dataclass
class Config:
    robot: str = "baxter"
    """Robot uid (``twin.robots``): its joint names and limits."""
    arms: list[str] = field(default_factory=lambda: ["left", "right"])
    """The arms this service drives."""
    driver: str = "sim"
    """Driver type (``services.arm.drivers``): ``sim`` drives the twin over the bus."""
    driver_module: str = ""
    """A module to import before the driver is looked up, where further drivers register."""
    control_hz: float = 100.0
    """Set points a second (Baxter's joint position control takes 100 Hz)."""
    max_decel_per_s: float = 10.0
    """How fast the speed scale may fall, per second (1 to 0 in 0.1 s)."""
    max_accel_per_s: float = 2.0
    """How fast the speed scale may rise, per second (0 to 1 in 0.5 s)."""
    start_tolerance_rad: float = 0.05
    """A trajectory that starts farther than this from the arm's position is refused."""
    collision_stop_s: float = 2.0
    """A contact between the worker and an arm (a ``collision`` event naming it, or no arm) holds that arm
    this long before it continues: the robot's protective stop and restart. 0: contacts do not stop it."""
    status_hz: float = 20.0
    """ArmStatus messages a second, per arm (and at once when the state changes)."""

    def __post_init__(self) -> None:
        if self.control_hz <= 0 or self.status_hz <= 0:
            raise ValueError("control_hz and status_hz must be above 0")
        if self.collision_stop_s < 0:
            raise ValueError(f"collision_stop_s must be 0 or more, not {self.collision_stop_s}")
        if not self.arms or any(a not in ("left", "right") for a in self.arms):
            raise ValueError(f"arms must be left and/or right, not {self.arms}")


PORTS = Ports(
    inputs={
        "safety": Input(topics.SAFETY, doc="the safety permits: without a fresh one the arms hold still"),
        "trajectory": Input(topics.TRAJECTORY, required=False, doc="trajectories to execute, per arm"),
        "gripper": Input(topics.GRIPPER_COMMAND, required=False, doc="gripper set points to pass on, per arm"),
        "estop": Input(topics.ESTOP, required=False, doc="emergency stop: both arms hold until it is released"),
        "joint_state": Input(topics.JOINT_STATE, required=False, doc="the sim driver's measured joints (the twin's)"),
        "gripper_state": Input(topics.GRIPPER_STATE, required=False, doc="the sim driver's measured grippers"),
        "collision": Input(topics.COLLISION, required=False, doc="worker-robot contacts: the arm touched holds for "
                           "collision_stop_s (a protective stop), then continues"),
        "clock": Input(topics.CLOCK, required=False, doc="a lockstep clock: one control period a step, answered "
                       "with step_done once its set points are sent; permits then expire in simulated time"),
    },
    outputs=(topics.JOINT_COMMAND, topics.GRIPPER_COMMAND, topics.ARM_STATUS, topics.STEP_DONE),
)
