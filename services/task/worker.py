"""The worker as obstacles for the planner: where the arms' motions must not go.

Consumes the worker's capsules (``services.safety.human.HumanShapes``: the safety service's model of the
body from the skeleton, with each end's filtered velocity) and, under the intent strategy, the areas its
hands are predicted to reach; produces ``proto.Shape``s (world frame, m) for a ``PlanRequest``'s
``obstacles``:

* each limb where it is now;
* where it will be ``horizon_s`` later at its measured velocity, and the paths of its two ends to there
  (a limb that moves sweeps the space between): a plan takes a few seconds to run and the worker does
  not wait for it;
* a box over each predicted area, from the bench top up to ``predicted_height_m``, drawn in from the
  area's edges by ``clearance_m`` so that the clearance the planner keeps from it ends at the area's
  edge (the arm may still work in the area next to it).

The planner keeps ``clearance_m`` from all of them beyond its margin (``PlanRequest.obstacle_clearance_m``).
``Bodies`` keeps the capsules' tracks from the skeleton frames, one per body.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from common.layout import Layout
from proto import Pose, Shape, ShapeKind, Skeleton
from services.safety.config import HumanConfig
from services.safety.human import BadSkeleton, HumanShapes, HumanTracker

__all__ = ["BadSkeleton", "Bodies", "area_obstacles", "body_obstacles", "capsule"]

GROUP = "worker"
MIN_SWEEP_M = 0.02
"""A limb end that moves less than this in ``horizon_s`` gets no swept copy."""
RESTART_S = 1.0
"""A frame this much older than a body's last one starts its track again (the twin started again, or
the lockstep clock came and times are simulated from then on), s."""


class Bodies:
    """The worker's bodies, one ``HumanTracker`` (the safety service's model) per skeleton body id."""

    def __init__(self, config: HumanConfig | None = None):
        self.config = config or HumanConfig()
        self._tracks: dict[int, HumanTracker] = {}

    def update(self, msg: Skeleton, time_s: float) -> None:
        """Take a frame captured at ``time_s``; BadSkeleton (and no change) if it cannot be used. A frame
        no newer than the body's last one, by less than ``RESTART_S``, is that frame again (a lockstep
        step handed out twice) and changes nothing; one older by more starts the body's track again."""
        track = self._tracks.get(msg.body_id)
        if track is not None and track.time_s is not None and time_s <= track.time_s:
            if time_s > track.time_s - RESTART_S:
                return
            track = None
        track = track or HumanTracker(self.config)
        track.update(msg, time_s)
        self._tracks[msg.body_id] = track

    def shapes(self) -> list[HumanShapes]:
        """Each body's capsules at its last frame."""
        return [t.shapes() for t in self._tracks.values() if t.time_s is not None]


def _xyzw_from_x_axis(direction: np.ndarray) -> tuple[float, float, float, float]:
    """The rotation that turns the x axis onto the unit vector ``direction``, as xyzw: about x cross
    ``direction``, (0, -z, y), by the angle between them (in scalars: the watch makes some 40 of these a
    decision, and numpy's cross product and norm on 3-vectors cost more than the rest of a capsule)."""
    dx, dy, dz = float(direction[0]), float(direction[1]), float(direction[2])
    s = math.hypot(dy, dz)
    if s < 1e-9:
        return (0.0, 0.0, 0.0, 1.0) if dx > 0 else (0.0, 0.0, 1.0, 0.0)  # a half turn about z
    half = math.atan2(s, dx) / 2
    k = math.sin(half) / s
    return (0.0, -dz * k, dy * k, math.cos(half))


def capsule(name: str, a: np.ndarray, b: np.ndarray, radius_m: float) -> Shape:
    """A capsule around the segment from ``a`` to ``b`` (a sphere when they meet)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    n = float(np.linalg.norm(d))
    centre = tuple(float(v) for v in (a + b) / 2)
    if n < 1e-6:
        return Shape(name=name, group=GROUP, kind=ShapeKind.SPHERE, size_m=(radius_m, 0.0, 0.0), pose=Pose(position_m=centre))
    return Shape(name=name, group=GROUP, kind=ShapeKind.CAPSULE, size_m=(radius_m, n / 2, 0.0),
                 pose=Pose(position_m=centre, orientation_xyzw=_xyzw_from_x_axis(d / n)))  # fmt: skip


def body_obstacles(body: HumanShapes, horizon_s: float) -> list[Shape]:
    """The limbs now, ``horizon_s`` ahead at their measured velocities, and the paths between."""
    out: list[Shape] = []
    va = np.where(body.speed_known_a[:, None], body.va_m_s, 0.0) * horizon_s
    vb = np.where(body.speed_known_b[:, None], body.vb_m_s, 0.0) * horizon_s
    for i, limb in enumerate(body.limbs):
        a, b, r = body.a_m[i], body.b_m[i], float(body.radius_m[i])
        if r <= 0:
            continue
        out.append(capsule(limb, a, b, r))
        moves_a, moves_b = float(np.linalg.norm(va[i])) >= MIN_SWEEP_M, float(np.linalg.norm(vb[i])) >= MIN_SWEEP_M
        if not (moves_a or moves_b):
            continue
        out.append(capsule(f"{limb}:ahead", a + va[i], b + vb[i], r))
        if moves_a:
            out.append(capsule(f"{limb}:path_a", a, a + va[i], r))
        if moves_b:
            out.append(capsule(f"{limb}:path_b", b, b + vb[i], r))
    return out


def area_obstacles(layout: Layout, areas: Iterable[str], *, height_m: float, clearance_m: float) -> list[Shape]:
    """Boxes over the named task areas (BL and BR are one box when both are named), from the bench top up
    to ``height_m`` above it, drawn in by ``clearance_m`` on every side but the bench."""
    names = set(areas)
    groups = [sorted(names & {"BL", "BR"})] if names & {"BL", "BR"} else []
    groups += [[n] for n in sorted(names - {"BL", "BR"})]
    top = layout.table_height_m
    out: list[Shape] = []
    for group in groups:
        parts = [layout.area(n) for n in group]
        x0, x1 = min(a.x_m[0] for a in parts) + clearance_m, max(a.x_m[1] for a in parts) - clearance_m
        y0, y1 = min(a.y_m[0] for a in parts) + clearance_m, max(a.y_m[1] for a in parts) - clearance_m
        z1 = top + height_m - clearance_m
        if x1 <= x0 or y1 <= y0 or z1 <= top:
            continue
        out.append(Shape(name=f"predicted:{'+'.join(group)}", group=GROUP, kind=ShapeKind.BOX,
                         size_m=((x1 - x0) / 2, (y1 - y0) / 2, (z1 - top) / 2),
                         pose=Pose(position_m=((x0 + x1) / 2, (y0 + y1) / 2, (top + z1) / 2))))  # fmt: skip
    return out
