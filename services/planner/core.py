"""The planner without I/O: IK and motion-plan requests (``proto.IkRequest``, ``proto.PlanRequest``) and the
arms' joint states in; answers (``proto.IkReply``, ``proto.PlanReply``) with timed trajectories out.

A plan is one or more segments, each a ``proto.Trajectory`` that starts and ends at rest: ``move`` (a
collision-free joint-space path found by OMPL, shortcut), then for a pick ``descend`` (straight along
the approach axis to the grasp) and ``retreat`` (straight back), or a ``line``. Every motion avoids the
robot itself, the bench, the request's obstacles and the other arm (held where it is, or swept along
its planned path), keeping ``collision_margin_m`` except near the start and the goal and along the
straight lines, where it must only not touch (a grasp is near the bench). Every failure is an answer:
an invalid request, an unreachable target, a start or goal in collision, a blocked approach, no path
within the time budget.

``Planner`` is thread-safe: queries are served one at a time, joint states may arrive meanwhile.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Sequence

import numpy as np

import common.geometry
import proto
from proto import (
    Header,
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
from proto.planning import DOWN_XYZW
from services.planner import cartesian, ik, ik_compiled, ompl_plan, timing
from services.planner.collision import (
    ArmBounds,
    CollisionScene,
    Obstacle,
    RobotGeometry,
    bench_obstacle,
    densify_segments,
    shape_capsules,
)
from services.planner.config import Config
from services.planner.kinematics import ArmKinematics, Pose, RobotKinematics

log = logging.getLogger("hrcell.planner")

#: A measured joint value this far outside its limit is taken as at the limit (encoder noise), rad.
LIMIT_SLACK_RAD = 1e-3


class RequestError(ValueError):
    """A request the planner cannot act on; the message says why."""


@dataclasses.dataclass
class _Figures:
    ik_s: float = 0.0
    search_s: float = 0.0
    checks: int = 0


class Planner:
    """Kinematics, IK, collision checking, planning and timing of one robot's two arms, in the cell's world."""

    def __init__(self, config: Config | None = None, *, kinematics: RobotKinematics | None = None,
                 geometry: RobotGeometry | None = None):  # fmt: skip
        self.config = config = config or Config()
        for name in ("time_budget_s", "motion_resolution_rad", "recheck_resolution_rad", "sweep_resolution_rad",
                     "sample_period_s", "cartesian_step_m", "cartesian_tolerance_m"):  # fmt: skip
            v = getattr(config, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"planner config {name} must be > 0, got {v!r}")
        for name in ("collision_margin_m", "self_margin_m", "relax_radius_rad", "simplify_time_s"):
            v = getattr(config, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"planner config {name} must be >= 0, got {v!r}")
        self.default_planner = ompl_plan.planner_name(config.planner)
        self.kin = kinematics or RobotKinematics.load(config.robot, config.layout)
        self.geometry = geometry or RobotGeometry(self.kin)
        # The path check's quick test, for arms that are a chain of revolute joints (the others: exact only).
        self._bounds = {side: ArmBounds(self.geometry, side) for side, arm in self.kin.arms.items() if arm.chain is not None}
        self.bench = bench_obstacle(self.kin) if config.include_bench else None
        self.ik_options = ik.IkOptions(restarts=config.ik_restarts)
        for arm in self.kin.arms.values():
            if arm.chain is None:
                log.warning("%s arm: the IK iterates in Python (%s)", arm.side, arm.chain_error)
        # Compiled once per machine (~20 s), then loaded from numba's cache (~1 s): not in a query.
        ik_compiled.warm_up(max(arm.dof for arm in self.kin.arms.values()))
        common.geometry.warm_up()  # the path checks' segment pairs, likewise
        self._rng = np.random.default_rng(config.seed)
        self._latest: dict[str, np.ndarray] = {}
        self._state_lock = threading.Lock()
        self._lock = threading.Lock()

    # --- state
    def update_joint_state(self, msg: proto.JointState) -> bool:
        """Keep an arm's latest measured joint values; False (ignored) when it is not one of this robot's
        arms or lacks one of its joints."""
        arm = self.kin.arms.get(msg.arm)
        if arm is None or len(msg.names) != len(msg.position_rad):
            return False
        by_name = dict(zip(msg.names, msg.position_rad))
        if not all(n in by_name for n in arm.joint_names):
            return False
        q = np.array([by_name[n] for n in arm.joint_names], dtype=float)
        if not np.all(np.isfinite(q)):
            return False
        with self._state_lock:
            self._latest[arm.side] = q
        return True

    def latest(self, arm: str) -> np.ndarray | None:
        """The arm's latest measured joint values, rad, or None before any arrived."""
        with self._state_lock:
            q = self._latest.get(arm)
        return None if q is None else q.copy()

    def end_effector(self, arm: str, q_rad: Sequence[float]) -> Pose:
        """The end effector's pose in the world at ``q_rad``."""
        a = self._arm(arm)
        return a.fk(a.check(q_rad), world=True)

    # --- the Python API: the same as the queries
    def solve_ik(self, arm: str, position_m: Sequence[float], orientation_xyzw: Sequence[float] = DOWN_XYZW,
                 mode: IkMode = IkMode.POSE, **fields) -> IkReply:  # fmt: skip
        """IK for a world target (``fields``: the other ``IkRequest`` fields)."""
        target = proto.Pose(position_m=tuple(position_m), orientation_xyzw=tuple(orientation_xyzw))
        return self.ik(IkRequest(header=Header(), arm=arm, target=target, mode=mode, **fields))

    def plan_joint(self, arm: str, goal_rad: Sequence[float], **fields) -> PlanReply:
        return self.plan(PlanRequest(header=Header(), arm=arm, kind=PlanKind.JOINT, goal_rad=list(goal_rad), **fields))

    def plan_home(self, arm: str, **fields) -> PlanReply:
        return self.plan(PlanRequest(header=Header(), arm=arm, kind=PlanKind.HOME, **fields))

    def plan_pick(self, arm: str, point_m: Sequence[float], orientation_xyzw: Sequence[float] = DOWN_XYZW,
                  **fields) -> PlanReply:  # fmt: skip
        """A pick of a world point: above it, straight down to it, straight back up."""
        target = proto.Pose(position_m=tuple(point_m), orientation_xyzw=tuple(orientation_xyzw))
        return self.plan(PlanRequest(header=Header(), arm=arm, kind=PlanKind.PICK, target=target, **fields))

    # --- queries
    def ik(self, req: IkRequest) -> IkReply:
        t0 = time.perf_counter()
        with self._lock:
            try:
                arm = self._arm(req.arm)
                target = ik.IkTarget(self._target_in_base(arm, req.target, req.header.frame_id), IkMode(req.mode))
                seed = self._seed(arm, req.seed_rad)
                options = self._ik_options(req.position_tolerance_m, req.orientation_tolerance_rad)
                scene = None
                if req.check_collisions:
                    scene = self._scene(arm, self._other(arm, [], fallback_home=True), req.obstacles, [])
            except RequestError as exc:
                return IkReply(header=Header(), arm=req.arm, success=False, failure=PlanFailure.INVALID_REQUEST,
                               reason=str(exc), solve_time_s=time.perf_counter() - t0)  # fmt: skip
            res = ik.solve(arm, target, seed, rng=self._rng, options=options, accept=scene.valid if scene else None)
            failure, reason = PlanFailure.NONE, ""
            if not res.success:
                failure, reason = _ik_failure(res, scene) if scene is not None else (PlanFailure.UNREACHABLE, res.reason)
        return IkReply(
            header=Header(), arm=arm.side, success=res.success, failure=failure, reason=reason,
            joint_names=list(arm.joint_names), position_rad=res.q_rad.tolist(),
            position_error_m=res.position_error_m, orientation_error_rad=res.orientation_error_rad,
            iterations=res.iterations, attempts=res.attempts, solve_time_s=time.perf_counter() - t0,
        )  # fmt: skip

    def plan(self, req: PlanRequest) -> PlanReply:
        t0 = time.perf_counter()
        figures = _Figures()
        with self._lock:
            try:
                reply = self._plan(req, t0, figures)
            except RequestError as exc:
                reply = PlanReply(header=Header(), arm=req.arm, kind=req.kind, success=False,
                                  failure=PlanFailure.INVALID_REQUEST, reason=str(exc))  # fmt: skip
        reply.planning_time_s = time.perf_counter() - t0
        reply.ik_time_s = figures.ik_s
        reply.search_time_s = figures.search_s
        reply.collision_checks = figures.checks
        return reply

    def check(self, req: PathCheckRequest, *, bounds: bool = True) -> PathCheckReply:
        """Whether the arm along ``req.path_rad`` keeps clear of ``req.obstacles`` (only them), checked at
        every configuration and between them every ``motion_resolution_rad`` (the search's: the watch of
        a running motion looks again at every decision).

        With ``bounds`` the arm's bounding capsules (``ArmBounds``) are tested against the obstacles' at
        every configuration first, and the exact test runs only where they come near; without, the exact
        test runs everywhere (the same answers, slower: the benchmark's comparison)."""
        t0 = time.perf_counter()
        c = self.config
        with self._lock:
            try:
                arm = self._arm(req.arm)
                if not req.path_rad:
                    raise RequestError("a path check needs at least one configuration in path_rad")
                path = self._path(arm, req.path_rad)
                _clearance(req.obstacle_clearance_m)
                quick = shape_capsules(req.obstacles, arm.world_in_base) if bounds and req.obstacles and arm.side in self._bounds else None
                obstacles = _obstacles(req.obstacles, req.obstacle_clearance_m) if quick is None else None
            except RequestError as exc:
                return PathCheckReply(header=Header(), arm=req.arm, success=False, failure=PlanFailure.INVALID_REQUEST,
                                      reason=str(exc), check_time_s=time.perf_counter() - t0)  # fmt: skip
            reply = PathCheckReply(header=Header(), arm=arm.side, success=True)
            if req.obstacles:
                dense, segment = densify_segments(path, c.motion_resolution_rad)
                if quick is None:
                    near = np.ones(len(dense), dtype=bool)
                else:  # the exact test where the bounds come near, against the obstacles they come near
                    near, met = self._bounds[arm.side].near(dense, quick, c.collision_margin_m + req.obstacle_clearance_m)
                    reply.collision_checks = len(dense)
                    if near.any():
                        obstacles = _obstacles([s for s, m in zip(req.obstacles, met, strict=True) if m], req.obstacle_clearance_m)
                scene = None
                for k in np.flatnonzero(near):
                    if scene is None:
                        other = self._other(arm, [], fallback_home=True)  # not checked: it only fills the model
                        scene = CollisionScene(self.geometry, arm.side, other, obstacles, margin_m=c.collision_margin_m,
                                               robot_pairs=False)  # fmt: skip
                    if not scene.valid(dense[k]):
                        reply.clear, reply.blocked_index = False, int(segment[k])
                        reply.contacts = [f"{a} / {b}" for a, b in scene.collisions(dense[k])]
                        break
                reply.collision_checks += scene.checks if scene is not None else 0
        reply.check_time_s = time.perf_counter() - t0
        return reply

    # --- planning
    def _plan(self, req: PlanRequest, t0: float, figures: _Figures) -> PlanReply:
        c = self.config
        arm = self._arm(req.arm)
        kind = PlanKind(req.kind)
        budget = req.time_budget_s or c.time_budget_s
        if not (math.isfinite(budget) and budget > 0):
            raise RequestError(f"time_budget_s must be > 0, got {req.time_budget_s}")
        if not (math.isfinite(req.speed_scale) and 0 < req.speed_scale <= 1):
            raise RequestError(f"speed_scale must be in (0, 1], got {req.speed_scale}")
        try:
            planner = ompl_plan.planner_name(req.planner or self.default_planner)
        except ValueError as exc:
            raise RequestError(str(exc)) from None
        start = self._start(arm, req.start_rad)
        other = self._other(arm, req.other_arm_rad, fallback_home=False)
        scene = self._scene(arm, other, req.obstacles, req.other_arm_path_rad, req.obstacle_clearance_m)

        def fail(failure: PlanFailure, reason: str) -> PlanReply:
            figures.checks = scene.checks
            return PlanReply(header=Header(), arm=arm.side, kind=kind, success=False, failure=failure, reason=reason,
                             joint_names=list(arm.joint_names), planner=planner)  # fmt: skip

        segments: list[tuple[str, np.ndarray]] = []
        if kind in (PlanKind.JOINT, PlanKind.HOME, PlanKind.POSE):
            if kind is PlanKind.HOME:
                goal = arm.home_rad.copy()
            elif kind is PlanKind.JOINT:
                goal = self._within_limits(arm, self._values(arm, req.goal_rad, "goal_rad") if req.goal_rad else None,
                                           "goal_rad")
            else:
                target = ik.IkTarget(self._target_in_base(arm, req.target, req.header.frame_id), IkMode(req.mode))
                res = ik.solve(arm, target, start, rng=self._rng, options=self.ik_options, accept=scene.valid_goal)
                figures.ik_s += res.solve_time_s
                if not res.success:
                    return fail(*_ik_failure(res, scene))
                goal = res.q_rad
            moved = self._move(scene, arm, start, goal, planner, budget - (time.perf_counter() - t0), figures)
            if not moved.success:
                return fail(moved.failure, moved.reason)
            segments.append(("move", moved.path))
        elif kind is PlanKind.LINE:
            offset = np.asarray(req.line_offset_m, dtype=float)
            if not np.all(np.isfinite(offset)) or float(np.linalg.norm(offset)) < 1e-6:
                raise RequestError(f"a line needs a non-zero line_offset_m, got {list(req.line_offset_m)}")
            if _frame(req.header.frame_id) == "world":
                offset = arm.world_in_base.rotation @ offset
            begin = arm.fk(start)
            line = self._line(arm, scene, start, Pose(begin.position_m + offset, begin.rotation), figures)
            if not line.success:
                return fail(line.failure, line.reason)
            segments.append(("line", line.path))
        elif kind is PlanKind.PICK:
            found = self._pick(req, arm, scene, start, planner, t0, budget, figures)
            if isinstance(found, tuple):
                return fail(*found)
            segments.extend(found)
        else:  # pragma: no cover - PlanKind is closed
            raise RequestError(f"unknown kind {req.kind!r}")
        figures.checks = scene.checks
        return self._reply(arm, kind, planner, segments, req.speed_scale)

    def _pick(self, req: PlanRequest, arm: ArmKinematics, scene: CollisionScene, start: np.ndarray, planner: str,
              t0: float, budget: float, figures: _Figures):  # fmt: skip
        """The segments of a pick, or (failure, reason)."""
        if not (math.isfinite(req.approach_distance_m) and req.approach_distance_m > 0):
            raise RequestError(f"approach_distance_m must be > 0, got {req.approach_distance_m}")
        if not (math.isfinite(req.retreat_distance_m) and req.retreat_distance_m >= 0):
            raise RequestError(f"retreat_distance_m must be >= 0, got {req.retreat_distance_m}")
        grasp = self._target_in_base(arm, req.target, req.header.frame_id)
        axis = grasp.rotation[:, 2]
        pre = Pose(grasp.position_m - req.approach_distance_m * axis, grasp.rotation)
        mode = IkMode(req.mode)
        failure: tuple[PlanFailure, str] = (PlanFailure.UNREACHABLE, "")
        descend = None
        # A pre-grasp configuration whose straight descent is blocked or not continuous: try another one.
        for attempt in range(3):
            seed = start if attempt == 0 else arm.random_configuration(self._rng)
            res = ik.solve(arm, ik.IkTarget(pre, mode), seed, rng=self._rng, options=self.ik_options, accept=scene.valid_goal)
            figures.ik_s += res.solve_time_s
            if not res.success:
                kind, reason = _ik_failure(res, scene)
                failure = (kind, f"the pre-grasp {req.approach_distance_m:g} m before the target: {reason}")
                break
            q_pre = res.q_rad
            line = self._line(arm, scene, q_pre, Pose(grasp.position_m, arm.fk(q_pre).rotation), figures)
            if line.success:
                descend = line.path
                break
            failure = (line.failure, f"the descent to the target: {line.reason}")
        if descend is None:
            return failure
        q_grasp = descend[-1]
        retreat = None
        if req.retreat_distance_m > 0:
            if math.isclose(req.retreat_distance_m, req.approach_distance_m):
                retreat = descend[::-1].copy()
            else:
                end = Pose(grasp.position_m - req.retreat_distance_m * axis, arm.fk(q_grasp).rotation)
                line = self._line(arm, scene, q_grasp, end, figures)
                if not line.success:
                    return (line.failure, f"the retreat from the target: {line.reason}")
                retreat = line.path
        moved = self._move(scene, arm, start, descend[0], planner, budget - (time.perf_counter() - t0), figures)
        if not moved.success:
            return (moved.failure, moved.reason)
        out = [("move", moved.path), ("descend", descend)]
        if retreat is not None:
            out.append(("retreat", retreat))
        return out

    def _move(self, scene: CollisionScene, arm: ArmKinematics, start: np.ndarray, goal: np.ndarray, planner: str,
              budget_s: float, figures: _Figures) -> ompl_plan.PathResult:  # fmt: skip
        c = self.config
        scene.relax_near([start, goal], c.relax_radius_rad)
        result = ompl_plan.plan_path(
            scene, start, goal, arm.lower_rad, arm.upper_rad, planner=planner, time_budget_s=budget_s,
            resolution_rad=c.motion_resolution_rad, recheck_resolution_rad=c.recheck_resolution_rad,
            simplify_time_s=c.simplify_time_s,
        )  # fmt: skip
        figures.search_s += result.search_time_s + result.simplify_time_s
        return result

    def _line(self, arm: ArmKinematics, scene: CollisionScene, start: np.ndarray, end: Pose,
              figures: _Figures) -> cartesian.LineResult:  # fmt: skip
        c = self.config
        result = cartesian.straight_line(
            arm, scene, start, end, step_m=c.cartesian_step_m, tolerance_m=c.cartesian_tolerance_m,
            resolution_rad=c.recheck_resolution_rad, ik_options=self.ik_options,
        )  # fmt: skip
        figures.ik_s += result.ik_time_s
        return result

    def _reply(self, arm: ArmKinematics, kind: PlanKind, planner: str, segments: list[tuple[str, np.ndarray]],
               speed_scale: float) -> PlanReply:  # fmt: skip
        out, length, duration = [], 0.0, 0.0
        for name, path in segments:
            timed = timing.parameterise(path, arm.max_velocity_rad_s, arm.max_acceleration_rad_s2, speed_scale=speed_scale)
            traj = timing.to_trajectory(timed, arm.side, arm.joint_names, period_s=self.config.sample_period_s,
                                        planner=planner)  # fmt: skip
            traj.tool_path_m = [
                tuple(float(v) for v in arm.fk(np.asarray(p.position_rad), world=True).position_m) for p in traj.points
            ]
            out.append(PlanSegment(name=name, trajectory=traj))
            length += ompl_plan.path_length(path)
            duration += timed.duration_s
        return PlanReply(
            header=Header(), arm=arm.side, kind=kind, success=True, joint_names=list(arm.joint_names), segments=out,
            goal_rad=segments[-1][1][-1].tolist(), planner=planner, path_length_rad=length, duration_s=duration,
        )  # fmt: skip

    # --- request parts
    def _arm(self, side: str) -> ArmKinematics:
        arm = self.kin.arms.get(side)
        if arm is None:
            raise RequestError(f"{self.kin.spec.uid} has no arm {side!r} (arms: {', '.join(self.kin.arms)})")
        return arm

    def _ik_options(self, position_tolerance_m: float, orientation_tolerance_rad: float) -> ik.IkOptions:
        try:
            return dataclasses.replace(self.ik_options, position_tolerance_m=position_tolerance_m,
                                       orientation_tolerance_rad=orientation_tolerance_rad)  # fmt: skip
        except ValueError as exc:
            raise RequestError(str(exc)) from None

    def _path(self, arm: ArmKinematics, path: Sequence[Sequence[float]]) -> np.ndarray:
        """A request's path (c, dof); a RequestError naming the first bad configuration."""
        try:
            out = np.array(path, dtype=float)
        except (TypeError, ValueError):
            out = None
        if out is None or out.ndim != 2 or out.shape[1] != arm.dof or not np.all(np.isfinite(out)):
            return np.array([self._values(arm, q, f"path_rad[{i}]") for i, q in enumerate(path)])
        return out

    def _values(self, arm: ArmKinematics, values: Sequence[float], what: str) -> np.ndarray:
        try:
            return arm.check(values, what)
        except ValueError as exc:
            raise RequestError(str(exc)) from None

    def _within_limits(self, arm: ArmKinematics, q: np.ndarray | None, what: str) -> np.ndarray:
        if q is None:
            raise RequestError(f"a joint goal needs {what} ({arm.dof} values)")
        outside = (q < arm.lower_rad - LIMIT_SLACK_RAD) | (q > arm.upper_rad + LIMIT_SLACK_RAD)
        if np.any(outside):
            names = [n for n, o in zip(arm.joint_names, outside) if o]
            raise RequestError(f"{what} of the {arm.side} arm is outside the joint limits at {', '.join(names)}")
        return np.clip(q, arm.lower_rad, arm.upper_rad)

    def _start(self, arm: ArmKinematics, start_rad: Sequence[float]) -> np.ndarray:
        if start_rad:
            return self._within_limits(arm, self._values(arm, start_rad, "start_rad"), "start_rad")
        q = self.latest(arm.side)
        if q is None:
            raise RequestError(f"no joint state of the {arm.side} arm has arrived: give start_rad")
        return self._within_limits(arm, q, "the measured state")

    def _seed(self, arm: ArmKinematics, seed_rad: Sequence[float]) -> np.ndarray:
        if seed_rad:
            return np.clip(self._values(arm, seed_rad, "seed_rad"), arm.lower_rad, arm.upper_rad)
        q = self.latest(arm.side)
        return arm.home_rad.copy() if q is None else np.clip(q, arm.lower_rad, arm.upper_rad)

    def _other(self, arm: ArmKinematics, other_rad: Sequence[float], *, fallback_home: bool) -> np.ndarray:
        other = self.kin.arms[next(s for s in self.kin.arms if s != arm.side)]
        if other_rad:
            return self._values(other, other_rad, "other_arm_rad")
        q = self.latest(other.side)
        if q is not None:
            return q
        if fallback_home:
            return other.home_rad.copy()
        raise RequestError(f"no joint state of the {other.side} arm has arrived: give other_arm_rad")

    def _target_in_base(self, arm: ArmKinematics, target: proto.Pose, frame_id: str) -> Pose:
        try:
            pose = Pose.from_xyzw(target.position_m, target.orientation_xyzw)
        except ValueError as exc:
            raise RequestError(f"target: {exc}") from None
        if not np.all(np.isfinite(pose.position_m)):
            raise RequestError(f"target position is not finite: {list(target.position_m)}")
        return arm.to_base(pose) if _frame(frame_id) == "world" else pose

    def _scene(self, arm: ArmKinematics, other: np.ndarray, shapes: Sequence[proto.Shape],
               other_path: Sequence[Sequence[float]], clearance_m: float = 0.0) -> CollisionScene:  # fmt: skip
        c = self.config
        obstacles = ([self.bench] if self.bench is not None else []) + _obstacles(shapes, clearance_m)
        sweep = None
        if other_path:
            other_arm = self.kin.arms[next(s for s in self.kin.arms if s != arm.side)]
            sweep = np.array([self._values(other_arm, q, "other_arm_path_rad") for q in other_path])
        return CollisionScene(
            self.geometry, arm.side, other, obstacles, other_path=sweep,
            margin_m=c.collision_margin_m,
            self_margin_m=c.self_margin_m, sweep_resolution_rad=c.sweep_resolution_rad,
        )  # fmt: skip


def _clearance(clearance_m: float) -> float:
    if not (math.isfinite(clearance_m) and clearance_m >= 0):
        raise RequestError(f"obstacle_clearance_m must be >= 0, got {clearance_m}")
    return clearance_m


def _obstacles(shapes: Sequence[proto.Shape], clearance_m: float) -> list[Obstacle]:
    """A request's obstacles, each to be kept ``clearance_m`` beyond the margin from."""
    _clearance(clearance_m)
    out = []
    for shape in shapes:
        try:
            out.append(Obstacle.from_shape(shape, clearance_m))
        except ValueError as exc:
            raise RequestError(f"obstacle {shape.name!r}: {exc}") from None
    return out


def _ik_failure(res: ik.IkResult, scene: CollisionScene) -> tuple[PlanFailure, str]:
    """Why an IK solve with a collision check failed: out of reach, or every solution in collision (and
    with what, at the last one)."""
    if not res.rejected:
        return PlanFailure.UNREACHABLE, res.reason
    pairs = scene.collisions(res.q_rad)
    shown = "; ".join(f"{a} / {b}" for a, b in pairs[:3])
    return PlanFailure.GOAL_IN_COLLISION, f"{res.reason}{': ' + shown if shown else ''}"


def _frame(frame_id: str) -> str:
    frame = frame_id or "world"
    if frame not in ("world", "base"):
        raise RequestError(f"targets are in frame 'world' or 'base', not {frame_id!r}")
    return frame
