"""The worker as capsules with speeds, from body-tracking skeleton frames.

Consumes ``proto.sensors.Skeleton`` frames (world frame, metres) with their times (s, on the service's
time base); produces ``HumanShapes``: per limb capsule (``HumanConfig.limbs``) its end points (m), radius
grown by the uncertainty of untracked joints (m), and its end points' filtered velocities (m/s), with
the speed to assume where no velocity is known.

Policies: a frame that is not in the world frame, lacks a limb joint, gives a limb joint a non-finite or
absurd coordinate, names a joint twice, or is not newer than the body's last frame is rejected
(``BadSkeleton``) and changes nothing; joints no limb uses are not read. Untracked or low-confidence
joints are used where the tracker puts them, their capsules inflated (``HumanConfig.untracked_*``), their
speed unknown, or bounded by their rigid group's measured speed (``HumanConfig.rigid_groups``). Velocities are finite differences of successive frames, low-pass filtered; after a gap,
or for a joint just seen again, the speed is unknown until two tracked frames follow each other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from proto.sensors import BODY_JOINTS, Skeleton
from services.safety.config import HumanConfig

MAX_COORDINATE_M = 50.0
WORLD_FRAME = "world"


class BadSkeleton(ValueError):
    """A skeleton frame the safety service cannot use; ``reason`` says why."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class HumanShapes:
    """The worker's capsules at one frame; arrays have one row per limb."""

    limbs: tuple[str, ...]
    a_m: np.ndarray
    b_m: np.ndarray
    radius_m: np.ndarray
    """The limb's radius plus the uncertainty of its untracked joints."""
    va_m_s: np.ndarray
    vb_m_s: np.ndarray
    speed_known_a: np.ndarray
    """(n,) bool: whether ``va_m_s`` is measured; where not, a speed must be assumed."""
    speed_known_b: np.ndarray
    speed_bound_a_m_s: np.ndarray
    """(n,) where ``va_m_s`` is not measured, the most it can be from the end's rigid group (m/s), else NaN:
    no bound, assume the standard's speed."""
    speed_bound_b_m_s: np.ndarray
    tracked: np.ndarray
    """(n,) bool: both end joints tracked with enough confidence."""
    time_s: float
    """When the frame describes the world (service time base)."""


def check_limbs(config: HumanConfig) -> None:
    """Raise ValueError if a limb names a joint the body tracker does not have."""
    known = set(BODY_JOINTS)
    for limb in config.limbs:
        for j in (limb.joint_a, limb.joint_b):
            if j not in known:
                raise ValueError(f"limb {limb.name}: {j!r} is not a body joint ({', '.join(BODY_JOINTS)})")


class HumanTracker:
    """One tracked body: the last frame's joints, their filtered velocities and tracking history."""

    def __init__(self, config: HumanConfig):
        check_limbs(config)
        self.config = config
        names: list[str] = []
        for limb in config.limbs:
            for j in (limb.joint_a, limb.joint_b):
                if j not in names:
                    names.append(j)
        self.joint_names = tuple(names)
        index = {n: i for i, n in enumerate(names)}
        self._ia = np.array([index[limb.joint_a] for limb in config.limbs])
        self._ib = np.array([index[limb.joint_b] for limb in config.limbs])
        self._radius = np.array([limb.radius_m for limb in config.limbs], dtype=float)
        self.limbs = tuple(limb.name for limb in config.limbs)
        groups = ([index[j] for j in group if j in index] for group in config.rigid_groups)
        self._groups = [np.array(g) for g in groups if g]
        n = len(names)
        self.time_s: float | None = None
        self.positions = np.zeros((n, 3))
        self.tracked = np.zeros(n, bool)
        self.velocity = np.zeros((n, 3))
        self.velocity_known = np.zeros(n, bool)
        self.last_tracked_s = np.full(n, -math.inf)

    def parse(self, msg: Skeleton) -> tuple[np.ndarray, np.ndarray]:
        """(positions (n, 3), tracked (n,)) of the needed joints; BadSkeleton if the frame is unusable."""
        frame = msg.header.frame_id
        if frame != WORLD_FRAME:
            raise BadSkeleton(f"frame_id {frame!r}: safety needs skeletons in the {WORLD_FRAME!r} frame")
        where: dict[str, int] = {}
        for i, joint in enumerate(msg.joints):
            if where.setdefault(joint.name, i) != i:
                raise BadSkeleton(f"joint {joint.name!r} appears twice")
        missing = [n for n in self.joint_names if n not in where]
        if missing:
            raise BadSkeleton(f"missing joints {', '.join(missing)}")
        used = [msg.joints[where[n]] for n in self.joint_names]
        xyz = np.array([j.xyz_m for j in used], dtype=float)
        confidence = np.array([j.confidence for j in used], dtype=float)
        bad = ~np.all(np.isfinite(xyz) & (np.abs(xyz) <= MAX_COORDINATE_M), axis=1) | ~np.isfinite(confidence)
        if bad.any():
            j = used[int(np.argmax(bad))]
            raise BadSkeleton(f"joint {j.name!r} at {j.xyz_m}, confidence {j.confidence}: not a joint in the cell")
        tracked = np.array([j.tracked for j in used], dtype=bool) & (confidence >= self.config.min_confidence)
        return xyz, tracked

    def update(self, msg: Skeleton, time_s: float) -> None:
        """Take one frame of this body at ``time_s``; BadSkeleton (and no change) if it cannot be used."""
        if not math.isfinite(time_s):
            raise BadSkeleton("the frame has no usable time")
        if self.time_s is not None and time_s <= self.time_s:
            raise BadSkeleton(f"frame at {time_s:.3f} s is not newer than the last one ({self.time_s:.3f} s)")
        xyz, tracked = self.parse(msg)
        cfg = self.config
        if self.time_s is None or time_s - self.time_s > cfg.max_gap_s:
            self.velocity[:] = 0.0
            self.velocity_known[:] = False
        else:
            dt = time_s - self.time_s
            both = tracked & self.tracked
            raw = (xyz - self.positions) / dt
            alpha = 1.0 - math.exp(-dt / cfg.velocity_time_constant_s)
            smoothed = self.velocity + alpha * (raw - self.velocity)
            # A joint whose filter was not running starts from the raw difference.
            self.velocity = np.where((both & self.velocity_known)[:, None], smoothed, np.where(both[:, None], raw, 0.0))
            self.velocity_known = both
        self.positions = xyz
        self.tracked = tracked
        self.last_tracked_s = np.where(tracked, time_s, self.last_tracked_s)
        self.time_s = time_s

    def margins(self) -> np.ndarray:
        """(n,) radius inflation of each joint, m: 0 when tracked, else growing since it was last tracked."""
        cfg = self.config
        assert self.time_s is not None
        unseen_s = self.time_s - self.last_tracked_s  # inf for a joint never tracked
        grown = np.minimum(cfg.untracked_margin_m + cfg.untracked_growth_m_s * unseen_s, cfg.untracked_max_margin_m)
        return np.where(self.tracked, 0.0, grown)

    def speed_bounds(self) -> np.ndarray:
        """(n,) per joint whose speed is not measured, the fastest measured speed of its rigid group plus
        the margin (m/s); NaN for measured joints and for joints with no measured group mate."""
        out = np.full(len(self.joint_names), np.nan)
        speed = np.linalg.norm(self.velocity, axis=1)
        for members in self._groups:
            measured = members[self.velocity_known[members]]
            if measured.size == 0:
                continue
            bound = float(speed[measured].max()) + self.config.rigid_speed_margin_m_s
            unmeasured = members[~self.velocity_known[members]]
            out[unmeasured] = np.fmax(out[unmeasured], bound)
        return out

    def shapes(self) -> HumanShapes:
        """The capsules at the last frame (call after at least one ``update``)."""
        if self.time_s is None:
            raise RuntimeError("no frame yet")
        m = self.margins()
        bound = self.speed_bounds()
        ia, ib = self._ia, self._ib
        return HumanShapes(
            limbs=self.limbs,
            a_m=self.positions[ia],
            b_m=self.positions[ib],
            radius_m=self._radius + np.maximum(m[ia], m[ib]),
            va_m_s=self.velocity[ia],
            vb_m_s=self.velocity[ib],
            speed_known_a=self.velocity_known[ia],
            speed_known_b=self.velocity_known[ib],
            speed_bound_a_m_s=bound[ia],
            speed_bound_b_m_s=bound[ib],
            tracked=self.tracked[ia] & self.tracked[ib],
            time_s=self.time_s,
        )
