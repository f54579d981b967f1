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

Watching (``blocked_ahead``): the next ``watch_horizon_s`` of a running trajectory, from the arm's
measured joints on (or from the trajectory's own points only: a retreat's end), is checked by the planner (its ``check`` query) against the worker's limbs (``around``'s
``watch`` shapes: not the predicted areas, which the strategy's flags answer), ``watch_clearance_m`` beyond
the margin; only when a limb comes within ``watch_reach_m`` of the tool's path there (the arm's links
reach no farther from it). ``hold`` keeps the arm where its joints were last measured.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable, Sequence

import msgspec
import numpy as np

from common.bus import Bus, BusError, BusTimeout
from common.layout import Layout
from proto import Header, JointState, Pose, Shape, ShapeKind, Trajectory, TrajectoryPoint, topics
from proto.planning import DOWN_XYZW, IkMode, PathCheckReply, PathCheckRequest, PlanKind, PlanReply, PlanRequest
from services.task.core import Goal, Plan

HOLD_S = 0.3
"""A hold lasts this long; then the cycle asks again, s."""
STILL_S = 0.05
"""A plan with one point (the arm is where it was sent already) stays there this long, s."""


def join_segments(reply: PlanReply) -> Trajectory:
    """The reply's segments one after the other, as one trajectory (a segment's first point, which is the
    previous one's last, is not repeated). A single point (a motion to where the arm is) stays there for
    ``STILL_S``: an arm executes only trajectories of two points or more."""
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
    if len(points) == 1:
        p = points[0]
        rest = [0.0] * len(p.position_rad)
        points.append(TrajectoryPoint(time_from_start_s=p.time_from_start_s + STILL_S, position_rad=p.position_rad,
                                      velocity_rad_s=rest, acceleration_rad_s2=rest))  # fmt: skip
        tool = tool * 2
    # The tool path goes along only when every segment carried one (it must match the points one to one).
    return Trajectory(header=Header(), arm=reply.arm, joint_names=list(reply.joint_names), points=points,
                      planner=reply.planner, tool_path_m=tool if len(tool) == len(points) else [])  # fmt: skip


class BusMotion:
    """``core.Motion`` through the planner service named ``planner`` in the cell."""

    def __init__(self, bus: Bus, cell: str, planner: str, robot: str, *, timeout_s: float = 2.0, layout: str = "picking-v1",
                 watch_horizon_s: float = 0.4, watch_clearance_m: float = 0.03, watch_reach_m: float = 0.6):  # fmt: skip
        self.bus = bus
        self.key = topics.key(cell, planner, topics.PLAN)
        self.check_key = topics.key(cell, planner, topics.CHECK)
        self.timeout_s = timeout_s
        self.watch_horizon_s, self.watch_clearance_m, self.watch_reach_m = watch_horizon_s, watch_clearance_m, watch_reach_m
        self._robot = robot
        self._layout = layout
        self._kin = None
        self._lock = threading.Lock()
        self._joints: dict[str, np.ndarray] = {}
        self._joint_names: dict[str, list[str]] = {}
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
        self._watched: list[Shape] | None = []
        self._watched_of: Callable[[], Sequence[Shape]] = list
        self.watch_checks = 0
        self.watch_blocked = 0
        self.watch_errors = 0
        self.last_block = ""

    def around(self, shapes: Sequence[Shape] | Callable[[], Sequence[Shape]], clearance_m: float,
               time_budget_s: float = 0.0, *, watch: Sequence[Shape] | Callable[[], Sequence[Shape]] = ()) -> None:  # fmt: skip
        """Plan the next motions around ``shapes`` (the worker; empty: no worker), ``clearance_m`` from
        them, each search within ``time_budget_s`` (0: the planner's), and check running motions against
        ``watch`` (``blocked_ahead``). A callable is called once, when first needed (most decisions ask
        for no motion)."""
        self._worker_of = shapes if callable(shapes) else (lambda: shapes)
        self._watched_of = watch if callable(watch) else (lambda: watch)
        self._worker = self._watched = None
        self._clearance_m, self._worker_budget_s = float(clearance_m), float(time_budget_s)

    def on_joint_state(self, key: str, msg: JointState) -> None:
        with self._lock:
            self._joints[msg.arm] = np.asarray(msg.position_rad, float)
            self._joint_names[msg.arm] = list(msg.names)

    def _with_worker(self, req: PlanRequest) -> PlanRequest | None:
        """``req`` around the worker (its shapes made now if not yet), or None when there is no worker."""
        if self._worker is None:
            self._worker = list(self._worker_of())
        if not self._worker:
            return None
        return msgspec.structs.replace(req, obstacles=self._worker, obstacle_clearance_m=self._clearance_m,
                                       time_budget_s=self._worker_budget_s)  # fmt: skip

    def _ask_around(self, req: PlanRequest) -> Plan:
        around = self._with_worker(req)
        if around is not None:
            try:
                reply = self.bus.request(self.key, around, PlanReply, timeout_s=self.timeout_s)
            except BusError as exc:  # no planner to answer (it may be starting): asking again would not help
                return self._unplanned(exc)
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
        except BusError as exc:
            return self._unplanned(exc)
        if not reply.success:
            self.failures += 1
            return Plan(None, f"{reply.failure}: {reply.reason}")
        return Plan(join_segments(reply))

    def _unplanned(self, exc: BusError) -> Plan:
        """No plan for a request the planner did not answer: an error reply, or none (``BusTimeout``: no
        planner up, or it is restarting; ``Plan.answered`` False)."""
        self.failures += 1
        return Plan(None, f"planner: {exc}", answered=not isinstance(exc, BusTimeout))

    @staticmethod
    def _point_request(arm: str, point_m) -> PlanRequest:
        target = Pose(position_m=tuple(float(v) for v in point_m), orientation_xyzw=DOWN_XYZW)
        return PlanRequest(header=Header(), arm=arm, kind=PlanKind.POSE, target=target, mode=IkMode.POSITION_APPROACH)

    def to_point(self, arm: str, point_m) -> Plan:
        return self._ask_around(self._point_request(arm, point_m))

    def line(self, arm: str, dz_m: float, dxy_m: tuple[float, float] = (0.0, 0.0)) -> Plan:
        offset = (float(dxy_m[0]), float(dxy_m[1]), float(dz_m))
        return self._ask(PlanRequest(header=Header(), arm=arm, kind=PlanKind.LINE, line_offset_m=offset))

    def home(self, arm: str) -> Plan:
        return self._ask_around(PlanRequest(header=Header(), arm=arm, kind=PlanKind.HOME))

    def around_only(self, arm: str, goal: Goal) -> Plan:
        kind, point = goal
        if kind not in ("point", "home") or (kind == "point" and point is None):
            return Plan(None, f"no motion around the worker to a {kind}")
        req = self._point_request(arm, point) if kind == "point" else PlanRequest(header=Header(), arm=arm, kind=PlanKind.HOME)
        around = self._with_worker(req)
        return Plan(None, "no worker to plan around") if around is None else self._ask(around)

    def blocked_ahead(self, arm: str, trajectory: Trajectory, from_s: float, *, from_now: bool = True) -> str:
        pts = trajectory.points
        if self.watch_horizon_s <= 0 or not pts or from_s >= pts[-1].time_from_start_s:
            return ""
        if self._watched is None:
            self._watched = list(self._watched_of())
        if not self._watched:
            return ""
        with self._lock:
            q_now = self._joints.get(arm)
        ahead = [k for k, p in enumerate(pts) if from_s < p.time_from_start_s <= from_s + self.watch_horizon_s]
        path = ([q_now.tolist()] if q_now is not None and from_now else []) + [list(pts[k].position_rad) for k in ahead]
        if not path:
            return ""
        tool = [trajectory.tool_path_m[k] for k in ahead] if len(trajectory.tool_path_m) == len(pts) else []
        now = self.gripper_position(arm) if from_now else None
        if now is not None:
            tool.append(tuple(now))
        if tool and _farther_than(np.asarray(tool, float), self._watched, self.watch_reach_m):
            return ""
        req = PathCheckRequest(header=Header(), arm=arm, path_rad=path, obstacles=self._watched,
                               obstacle_clearance_m=self.watch_clearance_m)  # fmt: skip
        try:
            reply = self.bus.request(self.check_key, req, PathCheckReply, timeout_s=self.timeout_s)
        except BusError:  # the safety service still stops the arm; the watch only spares it the contact
            self.watch_errors += 1
            return ""
        if not reply.success:
            self.watch_errors += 1
            return ""
        self.watch_checks += 1
        if reply.clear:
            return ""
        self.watch_blocked += 1
        self.last_block = ", ".join(reply.contacts[:2]) or "blocked"
        return self.last_block

    def hold(self, arm: str) -> Plan:
        with self._lock:
            q, names = self._joints.get(arm), self._joint_names.get(arm)
        if q is None or not names or len(names) != len(q):
            return Plan(None, "no joint state to hold at")
        rest = [0.0] * len(q)
        points = [TrajectoryPoint(time_from_start_s=t, position_rad=q.tolist(), velocity_rad_s=rest, acceleration_rad_s2=rest)
                  for t in (0.0, HOLD_S)]  # fmt: skip
        return Plan(Trajectory(header=Header(), arm=arm, joint_names=names, points=points, planner="hold"))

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


def _farther_than(points_m: np.ndarray, shapes: Sequence[Shape], reach_m: float) -> bool:
    """Whether every shape lies farther than ``reach_m`` from every point (by its bounding sphere)."""
    for shape in shapes:
        c = np.asarray(shape.pose.position_m, float)
        size = shape.size_m
        if shape.kind == ShapeKind.CAPSULE:
            bound = size[0] + size[1]
        elif shape.kind == ShapeKind.SPHERE:
            bound = size[0]
        elif shape.kind == ShapeKind.SEGMENT:
            bound = size[0] + float(np.linalg.norm(np.asarray(shape.end_m or c, float) - c))
        else:
            bound = float(np.linalg.norm(size))
        if float(np.min(np.linalg.norm(points_m - c, axis=1))) - bound <= reach_m:
            return False
    return True
