"""Human arm motion primitives: minimum-jerk reaches, re-planned (interrupted) reaches, arm IK, trunk lean
and head orientation. Pure numpy / scipy; world frame right-handed, z up, metres, seconds.

Consumes: points (3-vectors, m), velocities (m/s), accelerations (m/s^2), durations (s), the arm's
segment lengths (m). Produces:

* ``Quintic``: a fifth-order polynomial segment between two full kinematic states (position, velocity,
  acceleration at each end). With zero end velocities and accelerations it is the minimum-jerk
  point-to-point movement of Flash & Hogan (J. Neurosci. 1985): straight path, bell-shaped, symmetric
  speed profile with peak 1.875 d / T at mid-time. With a non-zero start state it is the minimum-jerk
  re-plan from wherever the hand is now (hesitation, change of mind, a target taken away).
  ``Quintic.state(t) -> (p, v, a)``.
* ``reach(p0, p1, peak_speed, ...)``: the min-jerk reach whose duration follows from its distance and
  the person's peak speed (T = 1.875 d / v_peak), optionally with a smooth vertical arc.
* ``replan(p, v, a, goal, ...)`` and ``stop(p, v, a, ...)``: quintics from a moving state.
* ``two_link_ik(shoulder, wrist, upper, fore, ...)``: analytic shoulder-elbow-wrist IK with a swivel angle.
* ``trunk_lean(...)``, ``look_rotation(...)``, ``slerp(...)``: posture helpers used by ``body``.
* ``CriticallyDamped``: a smooth, rate-limited follower (the worker's trunk follows its hands' goals).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


def cross3(a, b) -> np.ndarray:
    """The cross product of two 3-vectors; ``np.cross`` costs ten times as much for one pair."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))

MIN_JERK_PEAK_FACTOR = 1.875
"""Peak speed of a min-jerk movement of distance d and duration T is 1.875 d / T (at t = T/2)."""

_M_INV = np.linalg.inv(np.array([[1.0, 1.0, 1.0], [3.0, 4.0, 5.0], [6.0, 12.0, 20.0]]))


def _vec(x) -> np.ndarray:
    return np.asarray(x, dtype=float).reshape(3)


def min_jerk_duration(distance_m: float, peak_speed_m_s: float, min_duration_s: float = 0.0) -> float:
    """Duration (s) of a min-jerk movement of ``distance_m`` whose peak speed is ``peak_speed_m_s``."""
    if peak_speed_m_s <= 0:
        raise ValueError(f"peak_speed_m_s must be positive, got {peak_speed_m_s}")
    return max(float(min_duration_s), MIN_JERK_PEAK_FACTOR * float(distance_m) / float(peak_speed_m_s), 1e-3)


def _bump(tau: float) -> tuple[float, float, float]:
    """64 tau^3 (1-tau)^3 and its first two derivatives in tau: 0 with zero slope and curvature at both
    ends, 1 at tau = 1/2."""
    u = 1.0 - tau
    b = 64.0 * tau**3 * u**3
    db = 64.0 * (3 * tau**2 * u**3 - 3 * tau**3 * u**2)
    d2b = 64.0 * (6 * tau * u**3 - 18 * tau**2 * u**2 + 6 * tau**3 * u)
    return b, db, d2b


@dataclass(frozen=True)
class Quintic:
    """A quintic segment from (p0, v0, a0) at t = 0 to (p1, v1, a1) at t = ``duration_s``.

    ``arc_m`` (a 3-vector, default none) adds ``arc_m * 64 tau^3 (1 - tau)^3`` (tau = t / T): a smooth
    detour, e.g. lifting the hand over the bench, that leaves both end states unchanged. Before 0 the
    segment holds its start position; after ``duration_s`` it holds (p1, v1, a1) extrapolated at
    constant velocity if v1 is non-zero (it is zero for every segment the worker uses).
    """

    p0: np.ndarray
    p1: np.ndarray
    duration_s: float
    coeffs: np.ndarray  # (6, 3): x(tau) = sum_k coeffs[k] tau^k
    arc_m: np.ndarray | None = None

    @classmethod
    def between(cls, p0, v0, a0, p1, v1, a1, duration_s: float, arc_m=None) -> Quintic:
        """The quintic through the two kinematic states over ``duration_s`` seconds."""
        T = float(duration_s)
        if not T > 0:
            raise ValueError(f"duration_s must be positive, got {duration_s}")
        p0, v0, a0, p1, v1, a1 = (_vec(x) for x in (p0, v0, a0, p1, v1, a1))
        c0, c1, c2 = p0, v0 * T, a0 * T * T / 2.0
        rhs = np.stack([p1 - c0 - c1 - c2, v1 * T - c1 - 2 * c2, a1 * T * T - 2 * c2])
        c345 = _M_INV @ rhs
        coeffs = np.vstack([c0, c1, c2, c345])
        arc = None if arc_m is None else _vec(arc_m)
        return cls(p0=p0, p1=p1, duration_s=T, coeffs=coeffs, arc_m=arc)

    def state(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (m), velocity (m/s) and acceleration (m/s^2) at time ``t_s`` after the start."""
        T = self.duration_s
        if t_s <= 0.0:
            tau = 0.0
        elif t_s >= T:
            tau = 1.0
        else:
            tau = t_s / T
        c = self.coeffs
        p = c[0] + tau * (c[1] + tau * (c[2] + tau * (c[3] + tau * (c[4] + tau * c[5]))))
        dp = c[1] + tau * (2 * c[2] + tau * (3 * c[3] + tau * (4 * c[4] + tau * 5 * c[5])))
        d2p = 2 * c[2] + tau * (6 * c[3] + tau * (12 * c[4] + tau * 20 * c[5]))
        if self.arc_m is not None:
            b, db, d2b = _bump(tau)
            p = p + self.arc_m * b
            dp = dp + self.arc_m * db
            d2p = d2p + self.arc_m * d2b
        v, a = dp / T, d2p / (T * T)
        if t_s > T:  # hold the end state (extrapolate a non-zero end velocity)
            p = p + v * (t_s - T)
            a = np.zeros(3)
        elif t_s < 0.0:
            v, a = np.zeros(3), np.zeros(3)
        return p, v, a

    def done(self, t_s: float) -> bool:
        return t_s >= self.duration_s

    def phase(self, t_s: float) -> float:
        """The min-jerk phase s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 in [0, 1] (for blending orientation
        and hand shape along the segment)."""
        tau = min(max(t_s / self.duration_s, 0.0), 1.0)
        return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)


def min_jerk(p0, p1, duration_s: float, arc_m=None) -> Quintic:
    """The min-jerk movement from rest at ``p0`` to rest at ``p1`` in ``duration_s``."""
    z = np.zeros(3)
    return Quintic.between(p0, z, z, p1, z, z, duration_s, arc_m)


def reach(p0, p1, peak_speed_m_s: float, min_duration_s: float = 0.0, arc_height_m: float = 0.0) -> Quintic:
    """A min-jerk reach whose duration gives the peak speed ``peak_speed_m_s`` (T = 1.875 d / v_peak,
    at least ``min_duration_s``). ``arc_height_m`` lifts the middle of the path (z) by that much."""
    p0, p1 = _vec(p0), _vec(p1)
    T = min_jerk_duration(float(np.linalg.norm(p1 - p0)), peak_speed_m_s, min_duration_s)
    arc = np.array([0.0, 0.0, arc_height_m]) if arc_height_m else None
    return min_jerk(p0, p1, T, arc)


def replan(p, v, a, goal, peak_speed_m_s: float, min_duration_s: float = 0.0,
           arc_height_m: float = 0.0) -> Quintic:
    """A minimum-jerk segment from the current moving state (p, v, a) to rest at ``goal``.

    The duration follows from the remaining distance as for a fresh reach, lengthened when the hand is
    moving away from the goal (it must turn round) so that the re-plan does not ask for more than about
    the person's peak speed."""
    p, v, a, goal = _vec(p), _vec(v), _vec(a), _vec(goal)
    d = float(np.linalg.norm(goal - p))
    T = min_jerk_duration(d, peak_speed_m_s, min_duration_s)
    speed = float(np.linalg.norm(v))
    if speed > 1e-6:
        away = -float(np.dot(v, goal - p)) / max(d, 1e-9) if d > 1e-9 else speed
        T += max(0.0, away) / max(peak_speed_m_s, 1e-6) * 0.6
    arc = np.array([0.0, 0.0, arc_height_m]) if arc_height_m else None
    z = np.zeros(3)
    return Quintic.between(p, v, a, goal, z, z, T, arc)


def stop(p, v, a, duration_s: float) -> Quintic:
    """Come smoothly to rest from (p, v, a) within ``duration_s``, about half a uniform-deceleration
    distance ahead (v T / 2)."""
    p, v, a = _vec(p), _vec(v), _vec(a)
    z = np.zeros(3)
    return Quintic.between(p, v, a, p + 0.5 * v * duration_s, z, z, duration_s)


@dataclass(frozen=True)
class ArmIK:
    """The result of ``two_link_ik``: elbow and wrist (m, world), whether the target was reached, and the
    unit direction from the elbow circle's centre to the elbow (to pass back as ``previous``)."""

    elbow: np.ndarray
    wrist: np.ndarray
    reached: bool
    elbow_dir: np.ndarray


def _unit(x: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(x))
    return x / n if n > 1e-9 else fallback


def two_link_ik(shoulder, wrist_target, upper_m: float, fore_m: float, *, swivel_rad: float,
                outward, down=(0.0, 0.0, -1.0), previous=None, max_turn_rad: float | None = None) -> ArmIK:
    """Analytic IK of a 2-link arm (shoulder ball joint, elbow hinge).

    The wrist goes to ``wrist_target`` when it is within reach, else to the nearest point of the reachable
    shell along the shoulder-target line (``reached`` False). The elbow lies on the circle of solutions
    around the shoulder-wrist axis n, on the side of the reference direction
    ``cos(swivel) down + sin(swivel) outward`` (``down``: the direction the elbow hangs toward, straight
    down or down and back; ``outward``: the body's lateral side for this arm, right for the right arm):
    the point of the circle nearest that direction. The elbow moves continuously with the wrist, shoulder
    and reference (there is no side to flip), except where the arm points along the reference itself,
    where the nearest point turns fast round the circle: given the ``previous`` ``elbow_dir`` and
    ``max_turn_rad``, the elbow turns round the arm's axis no more than that toward it (a real elbow's
    swivel is as fast as the shoulder's rotation, not instantaneous). Segment lengths are exact:
    |elbow - shoulder| = ``upper_m`` and |wrist - elbow| = ``fore_m``.
    """
    s, w_t = _vec(shoulder), _vec(wrist_target)
    out = _unit(_vec(outward), np.array([1.0, 0.0, 0.0]))
    down = _unit(_vec(down), np.array([0.0, 0.0, -1.0]))
    l1, l2 = float(upper_m), float(fore_m)
    r = w_t - s
    d_raw = float(np.linalg.norm(r))
    n = _unit(r, down)
    d_min, d_max = abs(l1 - l2) + 1e-6, l1 + l2 - 1e-7
    d = min(max(d_raw, d_min), d_max)
    reached = d_min <= d_raw <= d_max or abs(d - d_raw) < 1e-6
    wrist = s + n * d
    # Elbow circle: centre along n at distance a from the shoulder, radius rho.
    a = (l1 * l1 - l2 * l2 + d * d) / (2.0 * d)
    rho = float(np.sqrt(max(l1 * l1 - a * a, 0.0)))
    ref = np.cos(swivel_rad) * down + np.sin(swivel_rad) * out
    u = _unit(ref - np.dot(ref, n) * n, _unit(out - np.dot(out, n) * n, _unit(cross3(n, [1.0, 0.0, 0.0]),
                                                                               np.array([0.0, 1.0, 0.0]))))
    if previous is not None and max_turn_rad is not None:
        u = _turn_toward(_vec(previous), u, n, max_turn_rad)
    elbow = s + a * n + rho * u
    return ArmIK(elbow=elbow, wrist=wrist, reached=bool(reached), elbow_dir=u)


def _turn_toward(previous: np.ndarray, u: np.ndarray, n: np.ndarray, max_turn_rad: float) -> np.ndarray:
    """``u`` (a unit vector perpendicular to the unit axis ``n``), unless it lies more than
    ``max_turn_rad`` round ``n`` from ``previous`` (projected on that plane): then ``previous`` turned
    that far toward it. A ``previous`` along ``n`` gives no direction, and ``u`` is kept."""
    prev = previous - np.dot(previous, n) * n
    norm = float(np.linalg.norm(prev))
    if norm <= 1e-6:
        return u
    prev = prev / norm
    angle = float(np.arctan2(np.dot(cross3(prev, u), n), np.dot(prev, u)))
    if abs(angle) <= max_turn_rad:
        return u
    turn = float(np.copysign(max_turn_rad, angle))
    return np.cos(turn) * prev + np.sin(turn) * cross3(n, prev)


class CriticallyDamped:
    """A critically damped second-order follower of a target (a vector), with a speed limit.

    ``x'' = w^2 (target - x) - 2 w x'``, stepped exactly for a target held over each step (stable at any
    dt), then the speed is clamped to ``max_rate``: a step change of the target is followed smoothly,
    with no jump in position or velocity, reaching 90 % of the change after 3.9 / w seconds (later where
    the speed limit binds). Used for the worker's trunk, which follows the posture its hands call for.
    """

    def __init__(self, x0, omega_rad_s: float, max_rate):
        if not omega_rad_s > 0:
            raise ValueError(f"omega_rad_s must be positive, got {omega_rad_s}")
        self.x = np.array(x0, float).ravel()
        self.v = np.zeros_like(self.x)
        self.omega = float(omega_rad_s)
        self.max_rate = np.broadcast_to(np.asarray(max_rate, float), self.x.shape).copy()

    def step(self, target, dt: float) -> np.ndarray:
        """Advance by ``dt`` seconds toward ``target``; returns the new position."""
        if not dt > 0:
            return self.x.copy()
        w = self.omega
        target = np.asarray(target, float)
        e0 = self.x - target
        b = self.v + w * e0
        decay = np.exp(-w * dt)
        x_new = target + (e0 + b * dt) * decay
        v_new = (self.v - w * b * dt) * decay
        limit = self.max_rate
        v_new = np.clip(v_new, -limit, limit)
        self.x = self.x + np.clip(x_new - self.x, -limit * dt, limit * dt)
        self.v = v_new
        return self.x.copy()


def smoothstep(x: float) -> float:
    """C1 ramp from 0 (x <= 0) to 1 (x >= 1)."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def trunk_lean(distance_m: float, reach_m: float, max_lean_rad: float, *, onset: float = 0.75,
               full: float = 1.25) -> float:
    """Forward trunk lean (rad) for a wrist ``distance_m`` from the upright shoulder: none while the
    target is within ``onset`` of the arm's reach, rising smoothly to ``max_lean_rad`` at ``full`` times
    the reach (people bend at the hips only for far targets)."""
    return max_lean_rad * smoothstep((distance_m / reach_m - onset) / (full - onset))


def look_rotation(forward, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """The rotation matrix whose columns are (right, forward, up') for a frame looking along
    ``forward`` (the body convention here: local y forward, z up, x right)."""
    f = _unit(_vec(forward), np.array([0.0, 1.0, 0.0]))
    up = _vec(up)
    right = _unit(cross3(f, up), _unit(cross3(f, [0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])))
    up2 = cross3(right, f)
    return np.column_stack([right, f, up2])


def head_rotation(facing, gaze_dir, *, yaw_share: float = 1.0, pitch_share: float = 1.0,
                  max_yaw_rad: float = 1.0, max_pitch_rad: float = 0.7) -> np.ndarray:
    """The head's rotation (columns right, forward, up) turned from the body's ``facing`` toward
    ``gaze_dir`` by ``yaw_share`` of the yaw and ``pitch_share`` of the pitch (the eyes turn the rest),
    clamped to a comfortable range of the neck. The head's direction changes continuously with
    ``gaze_dir``: a point behind (something under the chin while the trunk leans over it) turns the head
    as little as its mirror image in front would, none straight behind; a point nearly straight below or
    above turns it less the steeper it lies (the yaw of a vertical direction is undefined)."""
    f = _unit(_vec(facing) * np.array([1.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    g = _unit(_vec(gaze_dir), f)
    yaw_body = np.arctan2(f[1], f[0])
    yaw = np.arctan2(g[1], g[0]) - yaw_body
    yaw = (yaw + np.pi) % (2 * np.pi) - np.pi
    if abs(yaw) > np.pi / 2:
        yaw = float(np.copysign(np.pi - abs(yaw), yaw))
    horizontal = float(np.hypot(g[0], g[1]))
    yaw *= smoothstep(horizontal / 0.3)
    pitch = np.arctan2(g[2], horizontal)
    yaw = float(np.clip(yaw * yaw_share, -max_yaw_rad, max_yaw_rad))
    pitch = float(np.clip(pitch * pitch_share, -max_pitch_rad, max_pitch_rad))
    a = yaw_body + yaw
    direction = np.array([np.cos(a) * np.cos(pitch), np.sin(a) * np.cos(pitch), np.sin(pitch)])
    return look_rotation(direction)


def slerp(r0: np.ndarray, r1: np.ndarray, s: float) -> np.ndarray:
    """Spherical interpolation between rotation matrices ``r0`` (s = 0) and ``r1`` (s = 1)."""
    if s <= 0.0:
        return np.array(r0, float)
    if s >= 1.0:
        return np.array(r1, float)
    a, b = Rotation.from_matrix(r0), Rotation.from_matrix(r1)
    delta = (a.inv() * b).as_rotvec()
    return (a * Rotation.from_rotvec(delta * s)).as_matrix()
