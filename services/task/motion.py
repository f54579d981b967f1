"""The task's motions, asked of the planner service over the bus (its ``plan`` query).

Consumes the cycle's requests (a point for the gripper, a vertical line, home) and the arms' latest
joint states; produces ``core.Plan``s: the planned trajectory (its segments joined, each at rest at its
ends) or the planner's failure and reason. The arm's gripper position comes from forward kinematics of
the latest joint state (``services.planner.kinematics``).
"""

from __future__ import annotations

import threading

import numpy as np

from common.bus import Bus, BusError
from common.layout import Layout
from proto import Header, JointState, Pose, Trajectory, TrajectoryPoint, topics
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

    def on_joint_state(self, key: str, msg: JointState) -> None:
        with self._lock:
            self._joints[msg.arm] = np.asarray(msg.position_rad, float)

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
        return self._ask(PlanRequest(header=Header(), arm=arm, kind=PlanKind.POSE, target=target, mode=IkMode.POSITION_APPROACH))

    def line(self, arm: str, dz_m: float) -> Plan:
        return self._ask(PlanRequest(header=Header(), arm=arm, kind=PlanKind.LINE, line_offset_m=(0.0, 0.0, float(dz_m))))

    def home(self, arm: str) -> Plan:
        return self._ask(PlanRequest(header=Header(), arm=arm, kind=PlanKind.HOME))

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
