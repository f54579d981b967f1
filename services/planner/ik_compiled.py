"""The IK iteration of ``services.planner.ik`` compiled with numba: the same algorithm, step for step, over
the arm's serial chain as pinocchio reads it from the URDF (``kinematics.SerialChain``: every joint's
placement in its parent and its axis, and the end-effector frame's placement in the last joint).

``fk_jacobian`` composes the chain into the end effector's position, rotation and LOCAL_WORLD_ALIGNED
(6, n) Jacobian, as ``pinocchio.computeFrameJacobian`` gives them (the tests compare the two).
``run_attempts`` is the attempt loop of ``ik.solve`` without the interpreter around it: the parts of
one iteration were cheap calls (pinocchio's kinematics ~5 us, ``log3``, a 6x6 Cholesky solve), and the
Python between them cost more than all of them.

What cannot run compiled stays in Python (``ik.solve``): drawing the random restarts (from the caller's
generator, so results are reproducible) and the ``accept`` callback, which refuses solutions in
collision: ``run_attempts`` returns at the first configuration within the tolerances, with the index of
its attempt, and the search resumes after it when the callback refuses it.

Functions compile on their first call (~20 s here), and numba caches the machine code on disk
(``cache=True``, in ``__pycache__`` beside this file), so a later process loads it in about a second;
``warm_up`` compiles ahead of the first real query, and ``./run.sh`` runs it once after installing
(``python -m services.planner.ik_compiled``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

if TYPE_CHECKING:  # pragma: no cover - typing only
    from services.planner.kinematics import SerialChain

MODE_POSE, MODE_POSITION, MODE_APPROACH = 0, 1, 2
"""Task codes of ``run_attempts`` (``IkMode`` pose, position, position_approach)."""

def fk_jacobian(chain: SerialChain, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """End-effector position (3,), rotation (3, 3) and LOCAL_WORLD_ALIGNED Jacobian (6, n) of ``chain`` at
    ``q``, compiled (``ArmKinematics.fk_jacobian`` is pinocchio's)."""
    p, r, jac = np.empty(3), np.empty((3, 3)), np.empty((6, chain.dof))
    _fk_jacobian(np.asarray(q, dtype=float), chain.rotation, chain.position_m, chain.axis, chain.ee_rotation,
                 chain.ee_position_m, p, r, jac)  # fmt: skip
    return p, r, jac


@njit(cache=True)
def _fk_jacobian(q, rot, pos, axis, ee_rot, ee_pos, p_out, r_out, jac):  # pragma: no cover - compiled
    n = q.shape[0]
    r = np.eye(3)
    p = np.zeros(3)
    wa = np.empty((n, 3))
    pa = np.empty((n, 3))
    tmp = np.empty((3, 3))
    for i in range(n):
        # Frame of joint i: the parent's, times the placement, times the rotation about the axis.
        for a in range(3):
            s = p[a]
            for b in range(3):
                s += r[a, b] * pos[i, b]
            pa[i, a] = s
        for a in range(3):
            for b in range(3):
                s = 0.0
                for c in range(3):
                    s += r[a, c] * rot[i, c, b]
                tmp[a, b] = s
        for a in range(3):
            s = 0.0
            for b in range(3):
                s += tmp[a, b] * axis[i, b]
            wa[i, a] = s
        # Rodrigues: exp([axis] q) = I + sin q [axis] + (1 - cos q) [axis]^2
        x, y, z = axis[i, 0], axis[i, 1], axis[i, 2]
        sn, cs = math.sin(q[i]), math.cos(q[i])
        v = 1.0 - cs
        e00, e01, e02 = cs + x * x * v, x * y * v - z * sn, x * z * v + y * sn
        e10, e11, e12 = y * x * v + z * sn, cs + y * y * v, y * z * v - x * sn
        e20, e21, e22 = z * x * v - y * sn, z * y * v + x * sn, cs + z * z * v
        for a in range(3):
            t0, t1, t2 = tmp[a, 0], tmp[a, 1], tmp[a, 2]
            r[a, 0] = t0 * e00 + t1 * e10 + t2 * e20
            r[a, 1] = t0 * e01 + t1 * e11 + t2 * e21
            r[a, 2] = t0 * e02 + t1 * e12 + t2 * e22
        for a in range(3):
            p[a] = pa[i, a]
    for a in range(3):
        s = p[a]
        for b in range(3):
            s += r[a, b] * ee_pos[b]
        p_out[a] = s
        for b in range(3):
            s = 0.0
            for c in range(3):
                s += r[a, c] * ee_rot[c, b]
            r_out[a, b] = s
    for i in range(n):
        dx, dy, dz = p_out[0] - pa[i, 0], p_out[1] - pa[i, 1], p_out[2] - pa[i, 2]
        wx, wy, wz = wa[i, 0], wa[i, 1], wa[i, 2]
        jac[0, i] = wy * dz - wz * dy
        jac[1, i] = wz * dx - wx * dz
        jac[2, i] = wx * dy - wy * dx
        jac[3, i] = wx
        jac[4, i] = wy
        jac[5, i] = wz


@njit(cache=True)
def log3(r, out):  # pragma: no cover - compiled
    """The rotation vector of a rotation matrix into ``out`` (3,); returns its angle, rad (0..pi)."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    c = min(1.0, max(-1.0, 0.5 * (tr - 1.0)))
    theta = math.acos(c)
    vx, vy, vz = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]
    if theta < 1e-4:
        # sin(theta) / theta ~ 1 - theta^2 / 6
        k = 0.5 * (1.0 + theta * theta / 6.0)
        out[0], out[1], out[2] = k * vx, k * vy, k * vz
    elif theta < math.pi - 1e-3:
        k = 0.5 * theta / math.sin(theta)
        out[0], out[1], out[2] = k * vx, k * vy, k * vz
    else:
        # Near pi the skew part vanishes: the axis from the symmetric part, (R + Rᵀ) / 2 - cos θ I =
        # (1 - cos θ) a aᵀ, by its column of the largest diagonal; its sign from the skew part.
        col = 0
        if r[1, 1] > r[col, col]:
            col = 1
        if r[2, 2] > r[col, col]:
            col = 2
        b0 = 0.5 * (r[0, col] + r[col, 0]) - (c if col == 0 else 0.0)
        b1 = 0.5 * (r[1, col] + r[col, 1]) - (c if col == 1 else 0.0)
        b2 = 0.5 * (r[2, col] + r[col, 2]) - (c if col == 2 else 0.0)
        n = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
        if b0 * vx + b1 * vy + b2 * vz < 0.0:
            n = -n
        k = theta / n
        out[0], out[1], out[2] = k * b0, k * b1, k * b2
    return theta


@njit(cache=True)
def _task_error(mode, tp, tr, p, r, jac, e, jt):  # pragma: no cover - compiled
    """Fill the error ``e`` and task Jacobian ``jt`` (rows: 3 for position, else 6) at an end-effector pose
    (as ``ik._Task.error``); return (position error m, orientation or approach-axis error rad)."""
    n = jac.shape[1]
    e[0], e[1], e[2] = tp[0] - p[0], tp[1] - p[1], tp[2] - p[2]
    perr = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    for a in range(3):
        for j in range(n):
            jt[a, j] = jac[a, j]
    if mode == MODE_POSITION:
        return perr, 0.0
    if mode == MODE_POSE:
        # log3(R_target R^T)
        m = np.empty((3, 3))
        for a in range(3):
            for b in range(3):
                m[a, b] = tr[a, 0] * r[b, 0] + tr[a, 1] * r[b, 1] + tr[a, 2] * r[b, 2]
        er = np.empty(3)
        angle = log3(m, er)
        e[3], e[4], e[5] = er[0], er[1], er[2]
        for a in range(3, 6):
            for j in range(n):
                jt[a, j] = jac[a, j]
        return perr, angle
    # position_approach: turn the end effector's z axis onto the target's; rotation about it is free.
    a0, a1, a2 = r[0, 2], r[1, 2], r[2, 2]
    d0, d1, d2 = tr[0, 2], tr[1, 2], tr[2, 2]
    c0, c1, c2 = a1 * d2 - a2 * d1, a2 * d0 - a0 * d2, a0 * d1 - a1 * d0
    s = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    angle = math.atan2(s, a0 * d0 + a1 * d1 + a2 * d2)
    if s < 1e-12:
        if angle < 1.0:
            c0 = c1 = c2 = 0.0
            angle = 0.0
        else:
            # Opposite axes: any axis perpendicular to a will do (as ik._approach_error).
            if abs(a0) < 0.9:
                c0, c1, c2 = 0.0, a2, -a1
            else:
                c0, c1, c2 = -a2, 0.0, a0
            s = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
            c0, c1, c2 = c0 / s * angle, c1 / s * angle, c2 / s * angle
    else:
        k = angle / s
        c0, c1, c2 = c0 * k, c1 * k, c2 * k
    e[3], e[4], e[5] = c0, c1, c2
    for j in range(n):
        w0, w1, w2 = jac[3, j], jac[4, j], jac[5, j]
        dot = a0 * w0 + a1 * w1 + a2 * w2
        jt[3, j] = w0 - a0 * dot
        jt[4, j] = w1 - a1 * dot
        jt[5, j] = w2 - a2 * dot
    return perr, angle


@njit(cache=True)
def _cholesky_solve(a, b, m, y):  # pragma: no cover - compiled
    """Solve a y = b for the symmetric positive definite leading (m, m) block of ``a`` (overwritten by its
    Cholesky factor); False when it is not positive definite."""
    for j in range(m):
        s = a[j, j]
        for k in range(j):
            s -= a[j, k] * a[j, k]
        if s <= 0.0:
            return False
        d = math.sqrt(s)
        a[j, j] = d
        for i in range(j + 1, m):
            s = a[i, j]
            for k in range(j):
                s -= a[i, k] * a[j, k]
            a[i, j] = s / d
    for i in range(m):
        s = b[i]
        for k in range(i):
            s -= a[i, k] * y[k]
        y[i] = s / a[i, i]
    for i in range(m - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, m):
            s -= a[k, i] * y[k]
        y[i] = s / a[i, i]
    return True


@njit(cache=True)
def run_attempts(starts, lo, hi, rot, pos, axis, ee_rot, ee_pos, mode, tp, tr,
                 pos_tol, rot_tol, eps2, damping, error_damping, max_step, max_iterations, window, ratio,
                 q_out, best_q):  # fmt: skip  # pragma: no cover - compiled
    """Attempts from each row of ``starts`` in turn, exactly as ``ik.solve`` runs them.

    Returns ``(attempt, iterations, best_score, best_perr, best_rerr, perr, rerr)``: ``attempt`` is the
    row whose attempt reached the tolerances (its configuration in ``q_out``), or -1 when none did;
    ``best_q`` gets the configuration of the lowest score seen (``ik._score``), which the caller compares
    with ``best_score`` of earlier calls."""
    n = lo.shape[0]
    rows = 3 if mode == MODE_POSITION else 6
    p = np.empty(3)
    r = np.empty((3, 3))
    jac = np.empty((6, n))
    jt = np.empty((6, n))
    e = np.empty(6)
    e_prev = np.empty(6)
    a = np.empty((6, 6))
    y = np.empty(6)
    q = np.empty(n)
    scores = np.empty(max_iterations)
    dq = np.empty(n)
    iterations = 0
    best_score, best_perr, best_rerr = math.inf, math.inf, math.inf
    for attempt in range(starts.shape[0]):
        for j in range(n):
            q[j] = min(max(starts[attempt, j], lo[j]), hi[j])
        for k in range(max_iterations):
            _fk_jacobian(q, rot, pos, axis, ee_rot, ee_pos, p, r, jac)
            perr, rerr = _task_error(mode, tp, tr, p, r, jac, e, jt)
            score = perr + 0.1 * rerr
            if score < best_score:
                best_score, best_perr, best_rerr = score, perr, rerr
                best_q[:] = q
            if perr <= pos_tol and rerr <= rot_tol:
                q_out[:] = q
                return attempt, iterations, best_score, best_perr, best_rerr, perr, rerr
            if k > 0:
                # Eq. 5 on the change of the error, and the progress window (see ik.solve).
                dd = 0.0
                for i in range(rows):
                    d = e_prev[i] - e[i]
                    dd += d * d
                pp = max(p[0] * p[0] + p[1] * p[1] + p[2] * p[2], 1e-6)
                if dd <= eps2 * pp:
                    break
                if k >= window and score > ratio * scores[k - window]:
                    break
            scores[k] = score
            ee = 0.0
            for i in range(rows):
                e_prev[i] = e[i]
                ee += e[i] * e[i]
            iterations += 1
            lam = damping + error_damping * ee
            for i in range(rows):
                for m in range(i + 1):
                    s = 0.0
                    for j in range(n):
                        s += jt[i, j] * jt[m, j]
                    a[i, m] = s
                    a[m, i] = s
                a[i, i] += lam
            if not _cholesky_solve(a, e, rows, y):
                break
            biggest = 0.0
            for j in range(n):
                s = 0.0
                for i in range(rows):
                    s += jt[i, j] * y[i]
                dq[j] = s
                biggest = max(biggest, abs(s))
            scale = max_step / biggest if biggest > max_step else 1.0
            for j in range(n):
                q[j] = min(max(q[j] + dq[j] * scale, lo[j]), hi[j])
    return -1, iterations, best_score, best_perr, best_rerr, math.inf, math.inf


def warm_up(dof: int = 7) -> None:
    """Compile (or load from numba's cache) the functions, for any chain: the machine code depends on the
    arrays' types, not on their values."""
    chain_rotation, chain_position = np.tile(np.eye(3), (dof, 1, 1)), np.zeros((dof, 3))
    axis = np.tile(np.array([0.0, 0.0, 1.0]), (dof, 1))
    lo, hi = -np.ones(dof), np.ones(dof)
    q_out, best_q = np.empty(dof), np.empty(dof)
    eye = np.eye(3)
    for mode in (MODE_POSE, MODE_POSITION, MODE_APPROACH):
        run_attempts(np.zeros((1, dof)), lo, hi, chain_rotation, chain_position, axis, eye, np.zeros(3), mode,
                     np.zeros(3), eye, 1e-3, 1e-2, 1e-12, 1e-4, 0.01, 1.0, 2, 1, 0.7, q_out, best_q)  # fmt: skip


if __name__ == "__main__":  # ./run.sh compiles once after installing
    warm_up()
