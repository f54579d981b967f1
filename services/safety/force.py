"""HRC-IMC's virtual force (eq. 6), its superposition over the robot's links, and the safety state.

Consumes minimum distances (m) between the worker and each rigid body of an arm, with the unit
directions pushing each body away from the worker, and the time (s); produces the virtual forces F_vt
(N), the superposed force F_co (N) at the end-effector, how long it has been at WARNING or above (s),
and the ``SafetyLevel``.

Superposition: eq. 6 turns each body's distance into a repulsive force at its closest point, which the
paper exerts on the end-effector "after adjoint transformation". The adjoint carries a wrench from one
point to another without changing its force part (it adds only the moment r x F), so the force part of
the superposed end-effector wrench is the vector sum of the bodies' forces: F_co = sum_k F_vt(d_k) n_k.
Bodies are the arm's rigid bodies (one per arm joint; the gripper belongs to the wrist), not its
collision primitives, so that F_co does not depend on how finely a URDF cuts a link into shapes; and
bodies whose closest points lie together (``ForceConfig.contact_spacing_m``) count once, by the nearest
of them (``distinct_contacts``), so that F_co measures how many places of the arm the worker is near,
not how many short links a robot has there. (Counted each, the four bodies at Baxter's wrist reach the
danger force together with a hand 0.4 m away.)
"""

from __future__ import annotations

import math

import numpy as np

from proto.safety import SafetyLevel
from services.safety.config import ForceConfig

_ORDER = (SafetyLevel.SAFE, SafetyLevel.WARNING, SafetyLevel.DANGER)


def virtual_force(distance_m, config: ForceConfig) -> np.ndarray:
    """Eq. 6, F_vt = F_e / (1 + ((d_t - k_b) / k_a)^(2 k_c)), N, for each distance; F_e at d_t <= k_b.

    The bell of eq. 6 is symmetric about k_b; a repulsive force must not fall as the worker comes
    nearer still, so below k_b (and at overlap, d_t < 0) it stays at its peak F_e.
    """
    d = np.asarray(distance_m, dtype=float)
    x = np.maximum(d - config.k_b_m, 0.0) / config.k_a_m
    return config.force_e_n / (1.0 + x ** (2.0 * config.k_c))


def distinct_contacts(distances_m, points_m, spacing_m: float) -> np.ndarray:
    """(k,) bool: the bodies that count in the superposition. Taken nearest first, a body counts unless
    its closest point lies within ``spacing_m`` of the closest point of a body already counted: the
    wrist, the gripper and the end of the forearm around one hand are one contact region, whose force is
    that of its nearest body, not that force three times. 0 counts every body."""
    d = np.asarray(distances_m, dtype=float)
    pts = np.asarray(points_m, dtype=float).reshape(-1, 3)
    keep = np.zeros(len(d), bool)
    if spacing_m <= 0:
        keep[:] = True
        return keep
    gaps = np.linalg.norm(pts[:, None] - pts[None], axis=-1).tolist()  # once: the loop is over a few bodies
    kept: list[int] = []
    for k in np.argsort(d, kind="stable").tolist():
        if not math.isfinite(d[k]):
            break
        if all(gaps[k][j] >= spacing_m for j in kept):
            kept.append(k)
    keep[kept] = True
    return keep


def superposed_force(forces_n, directions) -> np.ndarray:
    """F_co: the vector sum of each body's force ``forces_n`` (k,) along its unit ``directions`` (k, 3)."""
    f = np.asarray(forces_n, dtype=float)
    n = np.asarray(directions, dtype=float).reshape(-1, 3)
    return (f[:, None] * n).sum(axis=0) if len(f) else np.zeros(3)


class LevelTracker:
    """The safety state of one arm from F_co over time.

    Raw level at each instant: DANGER when F_co >= ``danger_force_n``, or when the arm has moved with
    F_co at or above ``warning_force_n`` for ``danger_after_s`` (the duration criterion: the worker's
    exposure to a moving arm nearby); WARNING when at or above ``warning_force_n``; else SAFE. Rising is
    immediate; falling waits until the raw level has stayed lower for ``release_s``: the level is the
    highest raw level of the last ``release_s``.

    The exposure counts while the arm moves (``update(..., moving=True)``, the default) and restarts when
    F_co falls below the warning threshold or when the arm has stood still for ``release_s``: an arm
    stopped by the criterion gets going again (slowly, at WARNING) and is stopped again after another
    ``danger_after_s`` of motion. Counted over standing time as well, the criterion would hold an arm
    stopped for as long as a worker stands within the warning distance of it, and a worker who waits
    for that arm to move away never would (measured: the default cell's runs then ran into their time
    limit with the robot held at DANGER).
    """

    def __init__(self, config: ForceConfig):
        self.config = config
        self._last_seen: dict[SafetyLevel, float] = {}
        self.level = SafetyLevel.SAFE
        self.duration_s = 0.0
        """The exposure: time moving at WARNING force or above since it last restarted, s."""
        self._last_time_s: float | None = None
        self._still_since_s: float | None = None
        self._above = False

    def raw_level(self, force_n: float, time_s: float, moving: bool = True) -> SafetyLevel:
        cfg = self.config
        dt = 0.0 if self._last_time_s is None or time_s < self._last_time_s else time_s - self._last_time_s
        self._last_time_s = time_s
        if moving:
            self._still_since_s = None
        elif self._still_since_s is None or time_s < self._still_since_s:
            self._still_since_s = time_s
        above, was_above = force_n >= cfg.warning_force_n, self._above
        self._above = above
        if not above:
            self.duration_s = 0.0
        elif self._still_since_s is not None and time_s - self._still_since_s >= cfg.release_s:
            self.duration_s = 0.0
        elif moving and was_above:
            self.duration_s += dt
        if force_n >= cfg.danger_force_n or (cfg.danger_after_s > 0 and self.duration_s >= cfg.danger_after_s - 1e-9):
            return SafetyLevel.DANGER
        return SafetyLevel.WARNING if force_n >= cfg.warning_force_n else SafetyLevel.SAFE

    def update(self, force_n: float, time_s: float, moving: bool = True) -> SafetyLevel:
        """Take F_co (N) at ``time_s`` (s), and whether the arm moves; the level now."""
        raw = self.raw_level(force_n, time_s, moving)
        self._last_seen[raw] = time_s
        level = SafetyLevel.SAFE
        for candidate in _ORDER:
            seen = self._last_seen.get(candidate)
            if seen is not None and (candidate is raw or time_s - seen < self.config.release_s):
                level = candidate
        self.level = level
        return level

    def reset(self) -> None:
        """Forget the history (the arm's data went stale: start again from what comes next)."""
        self._last_seen.clear()
        self.duration_s = 0.0
        self._last_time_s = None
        self._still_since_s = None
        self._above = False
        self.level = SafetyLevel.SAFE


def force_speed_scale(level: SafetyLevel, force_n: float, config: ForceConfig) -> float:
    """The speed scale the force criterion allows: 1 SAFE, 0 DANGER; in WARNING from
    ``warning_max_scale`` at the warning threshold down to 0 at the danger threshold."""
    if level is SafetyLevel.DANGER:
        return 0.0
    if level is SafetyLevel.SAFE:
        return 1.0
    span = config.danger_force_n - config.warning_force_n
    frac = (config.danger_force_n - max(force_n, config.warning_force_n)) / span
    return float(np.clip(config.warning_max_scale * frac, 0.0, config.warning_max_scale))
