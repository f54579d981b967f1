"""Numerical inverse kinematics of one arm: an end-effector target in the base frame in, joint angles (rad)
within the joint limits out, with the errors reached and the work done.

The method is HRC-IMC's (eq. 1-5): the first-order Taylor step of the forward kinematics f with its
Jacobian J, θk+1 = θk + J⁺ (P - f(θk)), iterated until |f(θk) - f(θk+1)| / |f(θk)| <= ε. Here J⁺ is the
damped least-squares inverse Jᵀ (J Jᵀ + λ² I)⁻¹ (Levenberg-Marquardt damping λ² = λ0² + w ||e||², which
keeps steps bounded near singularities and far from the target and shrinks to a small λ0² at it), each
step is clipped to the joint limits and to ``max_step_rad``. An attempt ends with success as soon as the
error is within the tolerances; one that ends by eq. 5 (progress has stalled: a local minimum, or a
limit in the way), by ``max_iterations``, or early because its error has not fallen to
``progress_ratio`` of what it was ``progress_window`` iterations before (our addition: a hopeless attempt
costs a few iterations instead of dozens) restarts from a random configuration within the limits, up
to ``restarts`` times. The first attempt starts from the seed (the arm's current state, in use).

Targets (``IkMode``):

* ``pose``: position and orientation (6 equations);
* ``position``: position only (3);
* ``position_approach``: position, and the end effector's approach axis (its frame's z axis, from the
  flange to the fingertips on both robots) along the target orientation's z axis; the rotation about
  that axis is free (5). A top-down pick gives the target orientation a z axis pointing down.

The iterations run compiled (``services.planner.ik_compiled``, numba, over the chain pinocchio reads
from the URDF) when the arm's chain allows it, and in Python otherwise: the same steps, to rounding
(the tests compare them), the compiled ones about 8 times faster.

``solve_pinv`` is the plain baseline for the benchmark: the undamped pseudo-inverse step, no restarts,
no step limit (joint limits are clipped the same way, so that the comparison is about damping and
restarts).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dposv

from proto.planning import IkMode
from services.planner import ik_compiled
from services.planner.kinematics import ArmKinematics, Pose

_log3 = pin.log3


@dataclass(frozen=True)
class IkOptions:
    position_tolerance_m: float = 1e-3
    """Largest position error of a solution, m."""
    orientation_tolerance_rad: float = 1e-2
    """Largest orientation error (pose) or approach-axis error (position_approach), rad."""
    epsilon: float = 1e-6
    """ε of eq. 5: the relative change of f below which an attempt has stalled."""
    max_iterations: int = 40
    """Iterations of one attempt."""
    restarts: int = 100
    """Attempts from random configurations after the first one (from the seed)."""
    damping: float = 1e-4
    """λ0², the damping that stays when the error is zero (m² or rad²)."""
    error_damping: float = 0.01
    """w: the damping that grows with the squared error (λ² = λ0² + w ||e||²)."""
    max_step_rad: float = 1.0
    """Largest change of any joint in one step, rad."""
    progress_window: int = 3
    """An attempt restarts when its error is more than ``progress_ratio`` of what it was this many
    iterations before (a hopeless attempt is dropped early; not in the paper)."""
    progress_ratio: float = 0.7

    def __post_init__(self) -> None:
        for name in ("position_tolerance_m", "orientation_tolerance_rad", "epsilon", "max_step_rad"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"IK option {name} must be a positive number, got {v!r}")
        if self.max_iterations < 1 or self.restarts < 0 or self.progress_window < 1:
            raise ValueError("IK needs max_iterations >= 1, restarts >= 0 and progress_window >= 1")
        if not 0 < self.progress_ratio <= 1:
            raise ValueError(f"IK option progress_ratio must be in (0, 1], got {self.progress_ratio!r}")
        if self.damping < 0 or self.error_damping < 0:
            raise ValueError("IK damping terms must be >= 0")


@dataclass
class IkResult:
    """What an IK solve reached. ``q_rad`` is the best configuration found (the solution on success)."""

    success: bool
    q_rad: np.ndarray
    position_error_m: float
    orientation_error_rad: float
    iterations: int
    """Iterations over all attempts."""
    attempts: int
    rejected: int = 0
    """Solutions that reached the target but that ``accept`` refused (in collision, say)."""
    reason: str = ""
    solve_time_s: float = 0.0


@dataclass(frozen=True)
class IkTarget:
    """An end-effector target in the arm's base frame."""

    pose: Pose
    mode: IkMode = IkMode.POSE

    @staticmethod
    def in_world(arm: ArmKinematics, pose_world: Pose, mode: IkMode = IkMode.POSE) -> IkTarget:
        return IkTarget(arm.to_base(pose_world), IkMode(mode))


def _approach_error(a: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, float]:
    """Rotation vector (perpendicular to ``a``) that turns axis ``a`` onto axis ``d``, and its angle."""
    a0, a1, a2 = a.tolist()
    d0, d1, d2 = d.tolist()
    c0, c1, c2 = a1 * d2 - a2 * d1, a2 * d0 - a0 * d2, a0 * d1 - a1 * d0
    s = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    angle = math.atan2(s, a0 * d0 + a1 * d1 + a2 * d2)
    if s < 1e-12:
        if angle < 1.0:
            return np.zeros(3), 0.0
        # Opposite axes: any axis perpendicular to a will do.
        perp = np.cross(a, np.array([1.0, 0.0, 0.0]) if abs(a0) < 0.9 else np.array([0.0, 1.0, 0.0]))
        return perp / np.linalg.norm(perp) * angle, angle
    k = angle / s
    return np.array((c0 * k, c1 * k, c2 * k)), angle


_EYE = {3: np.eye(3), 6: np.eye(6)}


class _Task:
    """The error e and the task Jacobian of a target, at an end-effector pose; ``e`` and ``jt`` are
    arrays of this object, overwritten by each call of :meth:`error`."""

    def __init__(self, target: IkTarget):
        self.mode = IkMode(target.mode)
        self.p = np.asarray(target.pose.position_m, dtype=float)
        self.r = np.asarray(target.pose.rotation, dtype=float)
        self.axis = self.r[:, 2].copy()
        self.rows = 3 if self.mode is IkMode.POSITION else 6
        self.e = np.empty(self.rows)
        self.jt = np.empty((self.rows, 7))

    def error(self, p: np.ndarray, r: np.ndarray, jac: np.ndarray) -> tuple[float, float]:
        """Fill ``e`` and ``jt`` at an end-effector pose; return (position error m, orientation error rad)."""
        e = self.e
        np.subtract(self.p, p, out=e[:3])
        ep = e[:3]
        perr = math.sqrt(ep @ ep)
        if self.mode is IkMode.POSITION:
            self.jt = jac[:3]
            return perr, 0.0
        if self.mode is IkMode.POSE:
            er = _log3(self.r @ r.T)
            e[3:] = er
            self.jt = jac
            return perr, math.sqrt(er @ er)
        a = r[:, 2]
        er, angle = _approach_error(a, self.axis)
        e[3:] = er
        jt = self.jt
        jt[:3] = jac[:3]
        # The rotation about the approach axis is free: drop it from the angular rows.
        jw = jac[3:]
        jt[3:] = jw - np.outer(a, a @ jw)
        return perr, angle


def _converged(perr: float, rerr: float, options: IkOptions) -> bool:
    return perr <= options.position_tolerance_m and rerr <= options.orientation_tolerance_rad


def _score(perr: float, rerr: float) -> float:
    """One figure of how far an attempt is from its target: metres, with 0.1 m per radian."""
    return perr + 0.1 * rerr


def solve(
    arm: ArmKinematics,
    target: IkTarget,
    seed_rad: np.ndarray | None = None,
    *,
    rng: np.random.Generator | None = None,
    options: IkOptions = IkOptions(),
    accept: Callable[[np.ndarray], bool] | None = None,
    compiled: bool = True,
) -> IkResult:
    """Damped least-squares IK with joint limits and random restarts (see the module docstring).

    ``seed_rad`` starts the first attempt (default: the arm's home); ``accept`` may refuse a solution
    (it is then counted in ``rejected`` and the search goes on from a new random configuration).
    ``compiled`` runs the iterations in ``services.planner.ik_compiled`` (when the arm's chain has
    one, ``arm.chain``); otherwise, or with ``compiled=False``, they run here in Python, with
    pinocchio's kinematics: the same steps, to rounding, about 30 times slower.
    """
    t0 = time.perf_counter()
    rng = rng if rng is not None else np.random.default_rng()
    first = np.clip(arm.home_rad if seed_rad is None else np.asarray(seed_rad, dtype=float), arm.lower_rad, arm.upper_rad)
    run = _solve_compiled if compiled and arm.chain is not None else _solve_python
    return run(arm, target, first, rng, options, accept, t0)


_MODE_CODES = {IkMode.POSE: ik_compiled.MODE_POSE, IkMode.POSITION: ik_compiled.MODE_POSITION,
               IkMode.POSITION_APPROACH: ik_compiled.MODE_APPROACH}  # fmt: skip
_RESTART_CHUNK = 8
"""Random restarts drawn at a time for the compiled attempts."""


def _solve_compiled(arm: ArmKinematics, target: IkTarget, first: np.ndarray, rng: np.random.Generator,
                    options: IkOptions, accept: Callable[[np.ndarray], bool] | None, t0: float) -> IkResult:  # fmt: skip
    lo, hi = arm.lower_rad, arm.upper_rad
    chain = arm.chain
    mode = _MODE_CODES[IkMode(target.mode)]
    tp = np.ascontiguousarray(target.pose.position_m, dtype=float)
    tr = np.ascontiguousarray(target.pose.rotation, dtype=float)
    n = arm.dof
    q_out, best_buf = np.empty(n), np.empty(n)
    rows = np.ascontiguousarray(first, dtype=float).reshape(1, n)
    best_score, best_q, best_perr, best_rerr = math.inf, rows[0].copy(), math.inf, math.inf
    iterations = rejected = attempts = 0
    total = options.restarts + 1
    # Typed as the compiled code was compiled for (an int where a float is expected would compile anew).
    scalars = (float(options.position_tolerance_m), float(options.orientation_tolerance_rad),
               float(options.epsilon) ** 2, float(options.damping), float(options.error_damping),
               float(options.max_step_rad), int(options.max_iterations), int(options.progress_window),
               float(options.progress_ratio))  # fmt: skip
    while True:
        found, its, score, perr, rerr, sol_perr, sol_rerr = ik_compiled.run_attempts(
            rows, lo, hi, chain.rotation, chain.position_m, chain.axis, chain.ee_rotation, chain.ee_position_m,
            mode, tp, tr, *scalars, q_out, best_buf)  # fmt: skip
        iterations += its
        if score < best_score:
            best_score, best_q, best_perr, best_rerr = score, best_buf.copy(), perr, rerr
        if found >= 0:
            attempts += found + 1
            q = q_out.copy()
            if accept is None or accept(q):
                return IkResult(True, q, sol_perr, sol_rerr, iterations, attempts, rejected, "",
                                time.perf_counter() - t0)  # fmt: skip
            rejected += 1
            rows = rows[found + 1 :]
            if len(rows):
                continue
        else:
            attempts += len(rows)
        left = total - attempts
        if left <= 0:
            break
        rows = rng.uniform(lo, hi, size=(min(_RESTART_CHUNK, left), n))
    return IkResult(False, best_q, best_perr, best_rerr, iterations, attempts, rejected,
                    _failure_reason(options, attempts, rejected, best_perr, best_rerr), time.perf_counter() - t0)  # fmt: skip


def _failure_reason(options: IkOptions, attempts: int, rejected: int, best_perr: float, best_rerr: float) -> str:
    if rejected:
        return f"all {rejected} solutions found were refused (in collision)"
    return (f"no solution within {options.position_tolerance_m:g} m / {options.orientation_tolerance_rad:g} rad "
            f"in {attempts} attempts (best {best_perr:.4f} m, {best_rerr:.4f} rad)")  # fmt: skip


def _solve_python(arm: ArmKinematics, target: IkTarget, first: np.ndarray, rng: np.random.Generator,
                  options: IkOptions, accept: Callable[[np.ndarray], bool] | None, t0: float) -> IkResult:  # fmt: skip
    lo, hi = arm.lower_rad, arm.upper_rad
    task = _Task(target)
    e = task.e
    eye = _EYE[task.rows]
    fk_jacobian = arm.fk_jacobian
    q = first
    best_score, best_q, best_perr, best_rerr = math.inf, q, math.inf, math.inf
    iterations = rejected = attempts = 0
    max_step = options.max_step_rad
    window, ratio = options.progress_window, options.progress_ratio
    eps2 = options.epsilon**2
    e_prev = np.empty_like(e)
    for attempt in range(options.restarts + 1):
        attempts += 1
        if attempt:
            q = rng.uniform(lo, hi)
        scores: list[float] = []
        for k in range(options.max_iterations):
            p, r, jac = fk_jacobian(q)
            perr, rerr = task.error(p, r, jac)
            score = _score(perr, rerr)
            if score < best_score:
                best_score, best_q, best_perr, best_rerr = score, q, perr, rerr
            if perr <= options.position_tolerance_m and rerr <= options.orientation_tolerance_rad:
                if accept is None or accept(q):
                    return IkResult(True, q.copy(), perr, rerr, iterations, attempts, rejected,
                                    "", time.perf_counter() - t0)  # fmt: skip
                rejected += 1
                break
            if k:
                # Eq. 5, |f(θk) - f(θk+1)| / |f(θk)| <= ε: the target is fixed, so the change of f is
                # the change of the error; |f| is the end effector's distance from the base origin.
                d = e_prev - e
                if d @ d <= eps2 * max(p @ p, 1e-6):
                    break
                # Restart early when the error has not fallen enough over the last iterations.
                if k >= window and score > ratio * scores[k - window]:
                    break
            scores.append(score)
            e_prev[:] = e
            iterations += 1
            jt = task.jt
            a = jt @ jt.T
            a += (options.damping + options.error_damping * float(e @ e)) * eye
            # J Jᵀ + λ² I is symmetric positive definite: a Cholesky solve (LAPACK posv) is the cheapest.
            _, y, info = dposv(a, e)
            if info != 0:  # pragma: no cover - only with λ0² = 0 at an exact singularity
                y = np.linalg.lstsq(a, e, rcond=None)[0]
            dq = jt.T @ y
            biggest = float(np.abs(dq).max())
            if biggest > max_step:
                dq *= max_step / biggest
            q = np.minimum(np.maximum(q + dq, lo), hi)
    return IkResult(False, best_q.copy(), best_perr, best_rerr, iterations, attempts, rejected,
                    _failure_reason(options, attempts, rejected, best_perr, best_rerr), time.perf_counter() - t0)  # fmt: skip


def solve_pinv(
    arm: ArmKinematics,
    target: IkTarget,
    seed_rad: np.ndarray,
    *,
    options: IkOptions = IkOptions(),
) -> IkResult:
    """The baseline: θk+1 = θk + pinv(J) (P - f(θk)) from ``seed_rad`` until the tolerances are met, eq. 5
    says it has stalled, or ``max_iterations`` (no damping, no restarts, no step limit)."""
    t0 = time.perf_counter()
    lo, hi = arm.lower_rad, arm.upper_rad
    task = _Task(target)
    e = task.e
    q = np.clip(np.asarray(seed_rad, dtype=float), lo, hi)
    e_prev = np.empty_like(e)
    eps2 = options.epsilon**2
    iterations = 0
    perr = rerr = math.inf
    for k in range(options.max_iterations):
        p, r, jac = arm.fk_jacobian(q)
        perr, rerr = task.error(p, r, jac)
        if _converged(perr, rerr, options):
            return IkResult(True, q.copy(), perr, rerr, iterations, 1, 0, "", time.perf_counter() - t0)
        if k:
            d = e_prev - e
            if d @ d <= eps2 * max(p @ p, 1e-6):
                break
        e_prev[:] = e
        iterations += 1
        q = np.minimum(np.maximum(q + np.linalg.pinv(task.jt) @ e, lo), hi)
    return IkResult(False, q.copy(), perr, rerr, iterations, 1, 0, "did not converge", time.perf_counter() - t0)
