"""The task's motions, asked of the planner service over the bus (its ``plan`` query).

Consumes the cycle's requests (a point for the gripper, a vertical line, home) and the arms' latest
joint states; produces ``core.Plan``s: the planned trajectory (its segments joined, each at rest at its
ends) or the planner's failure and reason. The arm's gripper position comes from forward kinematics of
the latest joint state (``services.planner.kinematics``).

Around the worker (``around``): motions to a point and home are first asked with the worker's shapes as
obstacles (``services.task.worker``), kept ``clearance_m`` from along the way; when the planner finds no
such motion (the goal or the start in contact with the worker, no path within the budget), the same
motion is asked without them, as the cell did before it looked at the worker; ``detours_planned`` and
``detours_refused`` count the two outcomes, ``refusals`` the planner's reasons. Straight lines (descents,
releases, the evasion of AVOID) never take them: they leave or reach a place next to the worker on
purpose.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable, Sequence

import msgspec
import numpy as np

from common.bus import Bus, BusError
from common.layout import Layout
from proto import Header, JointState, Pose, Shape, Trajectory, TrajectoryPoint, topics
from proto.planning import DOWN_XYZW, IkMode, PlanKind, PlanReply, PlanRequest
from services.task.core import Plan


def join_segments(reply: PlanReply) -> Trajectory:
    """The reply's segments one after the other, as one trajectory (a segment's first point, which is the
    previous one's last, is not repeated)."""
    points: list[TrajectoryPoint] = []
    tool: list[tuple[float, float, float]] = []
    offset = 0.0
    for seg in reply.segments:
        pts = seg.trajectory.points
        path = seg.trajectory.tool_path_m if len(seg.trajectory.tool_path_m) == len(pts) else []
        for k, p in enumerate(pts):
            if points and k == 0:
                continue
            if path:
                tool.append(path[k])
            points.append(TrajectoryPoint(time_from_start_s=offset + p.time_from_start_s, position_rad=p.position_rad,
                                          velocity_rad_s=p.velocity_rad_s, acceleration_rad_s2=p.acceleration_rad_s2))  # fmt: skip
        if pts:
            offset += pts[-1].time_from_start_s
    # The tool path goes along only when every segment carried one (it must match the points one to one).
    return Trajectory(header=Header(), arm=reply.arm, joint_names=list(reply.joint_names), points=points,
                      planner=reply.planner, tool_path_m=tool if len(tool) == len(points) else [])  # fmt: skip


class BusMotion:
    """``core.Motion`` through the planner service named ``planner`` in the cell."""

    def __init__(self, bus: Bus, cell: str, planner: str, robot: str, *, timeout_s: float = 2.0, layout: str = "picking-v1"):
        self.bus = bus
        self.key = topics.key(cell, planner, topics.PLAN)
        self.timeout_s = timeout_s
        self._robot = robot
        self._layout = layout
        self._kin = None
        self._lock = threading.Lock()
        self._joints: dict[str, np.ndarray] = {}
        self.failures = 0
        self._worker: list[Shape] | None = []
        self._worker_of: Callable[[], Sequence[Shape]] = list
        self._clearance_m = 0.0
        self._worker_budget_s = 0.0
        self.detours_planned = 0
        self.detours_refused = 0
        self.refusals: collections.Counter[str] = collections.Counter()
        """Why motions were planned without the worker: the planner's failure kinds."""
        self.last_refusal = ""

    def around(self, shapes: Sequence[Shape] | Callable[[], Sequence[Shape]], clearance_m: float,
               time_budget_s: float = 0.0) -> None:  # fmt: skip
        """Plan the next motions around ``shapes`` (the worker; empty: no worker), ``clearance_m`` from
        them, each search within ``time_budget_s`` (0: the planner's). A callable is called once, when a
        motion is first asked (most decisions ask for none)."""
        self._worker_of = shapes if callable(shapes) else (lambda: shapes)
        self._worker = None
        self._clearance_m, self._worker_budget_s = float(clearance_m), float(time_budget_s)

    def on_joint_state(self, key: str, msg: JointState) -> None:
        with self._lock:
            self._joints[msg.arm] = np.asarray(msg.position_rad, float)

    def _ask_around(self, req: PlanRequest) -> Plan:
        if self._worker is None:
            self._worker = list(self._worker_of())
        if self._worker:
            around = msgspec.structs.replace(req, obstacles=self._worker, obstacle_clearance_m=self._clearance_m,
                                             time_budget_s=self._worker_budget_s)  # fmt: skip
            try:
                reply = self.bus.request(self.key, around, PlanReply, timeout_s=self.timeout_s)
            except BusError as exc:  # no planner to answer (it may be starting): asking again would not help
                self.failures += 1
                return Plan(None, f"planner: {exc}")
            if reply.success:
                self.detours_planned += 1
                return Plan(join_segments(reply))
            self.detours_refused += 1
            self.refusals[str(reply.failure)] += 1
            self.last_refusal = f"{reply.failure}: {reply.reason}"
        return self._ask(req)

    def _ask(self, req: PlanRequest) -> Plan:
        try:
            reply = self.bus.request(self.key, req, PlanReply, timeout_s=self.timeout_s)
        except BusError as exc:  # BusTimeout too
            self.failures += 1
            return Plan(None, f"planner: {exc}")
        if not reply.success:
            self.failures += 1
            return Plan(None, f"{reply.failure}: {reply.reason}")
        return Plan(join_segments(reply))

    def to_point(self, arm: str, point_m) -> Plan:
        target = Pose(position_m=tuple(float(v) for v in point_m), orientation_xyzw=DOWN_XYZW)
        return self._ask_around(PlanRequest(header=Header(), arm=arm, kind=PlanKind.POSE, target=target,
                                            mode=IkMode.POSITION_APPROACH))  # fmt: skip

    def line(self, arm: str, dz_m: float, dxy_m: tuple[float, float] = (0.0, 0.0)) -> Plan:
        offset = (float(dxy_m[0]), float(dxy_m[1]), float(dz_m))
        return self._ask(PlanRequest(header=Header(), arm=arm, kind=PlanKind.LINE, line_offset_m=offset))

    def home(self, arm: str) -> Plan:
        return self._ask_around(PlanRequest(header=Header(), arm=arm, kind=PlanKind.HOME))

    def gripper_position(self, arm: str) -> np.ndarray | None:
        """The end effector's position in the world from the arm's latest joint state, m."""
        with self._lock:
            q = self._joints.get(arm)
        if q is None:
            return None
        if self._kin is None:
            from services.planner.kinematics import RobotKinematics

            self._kin = RobotKinematics.load(self._robot, self._layout)
        return np.asarray(self._kin.arm(arm).fk(q, world=True).position_m, float)


def area_below(p: np.ndarray | None, layout: Layout) -> str | None:
    """The collaborative task area under a point (world frame, m), or None."""
    if p is None:
        return None
    area = layout.task_area_of(p)
    return area if layout.area(area).contains_xy(p[0], p[1]) and layout.intent_name(area) in ("A", "B", "C") else None
