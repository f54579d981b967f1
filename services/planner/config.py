"""Config and ports of the planner service."""

from __future__ import annotations

from dataclasses import dataclass

from common.ports import Input, Ports
from proto import topics


@dataclass
class Config:
    robot: str = "baxter"
    """Robot uid (``twin.robots``): baxter or yumi; the twin's robot."""
    layout: str = "picking-v1"
    """The cell's layout (``common.layout``): where the robot stands and the bench."""
    planner: str = "rrtconnect"
    """OMPL planner of a query that names none: rrtconnect, rrt, rrtstar, prm, bitstar, ... (see
    ``services.planner.ompl_plan.PLANNERS``)."""
    time_budget_s: float = 1.0
    """Time a plan query may take when it gives none, s."""
    collision_margin_m: float = 0.01
    """Clearance kept from obstacles, the bench and the other arm, m."""
    self_margin_m: float = 0.0
    """Clearance kept between the robot's own links, m (adjacent links of a primitive URDF touch)."""
    relax_radius_rad: float = 0.3
    """Near the start and the goal of a motion (joint-space distance, rad), and along straight approach
    and retreat lines, a configuration need only be free of contact: a grasp may be closer to the bench
    than ``collision_margin_m``."""
    motion_resolution_rad: float = 0.02
    """Joint-space step of the collision checks while searching, rad."""
    recheck_resolution_rad: float = 0.005
    """Joint-space step of the final dense check of every path, rad."""
    sweep_resolution_rad: float = 0.05
    """Joint-space step of the copies of the other arm along its path, when a query gives one, rad."""
    simplify_time_s: float = 0.02
    """OMPL's path simplification, at most, s."""
    sample_period_s: float = 0.02
    """Trajectory points at most this far apart, s (and at every segment's ends)."""
    cartesian_step_m: float = 0.01
    """Waypoints of a straight approach or retreat, m apart."""
    cartesian_tolerance_m: float = 0.003
    """How far the end effector may leave a straight approach or retreat line, m."""
    ik_restarts: int = 100
    """IK attempts from random configurations after the one from the seed."""
    include_bench: bool = True
    """Avoid the layout's bench (a block from the floor to its top)."""
    seed: int = 0
    """Seed of the random restarts."""


PORTS = Ports(
    inputs={
        "joint_state": Input(topics.JOINT_STATE, required=False, doc="the arms' joint states: a query may start from them"),
    },
    outputs=(),
)
