"""Distances between capsules (analytic, vectorised) and between a capsule and a convex hull (coal).

Consumes segment end points (m, any common frame) and radii; produces surface distances (m, negative
when the shapes overlap: minus the depth along the line between the segments) and the closest points
on each surface.

The segment and capsule pairs are computed compiled (numba, ``_segments`` and ``_capsules``: one loop over
the pairs), not as numpy expressions over arrays: the safety service judges 10 limbs against some 17
capsules of each arm up to 50 times a second, and there the 40-odd numpy calls on arrays of 170
elements took 0.6-1.0 ms a judgement, nearly all of it the calls' own overhead; compiled, 0.08 ms
(``bench/safety.py``'s evaluation figure has the whole judgement). They compile on the first call (a
few seconds) and numba caches the machine code beside this file, as for the planner's IK (``./run.sh``
compiles both once).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

_EPS = 1e-12


@dataclass(frozen=True)
class SegmentPairs:
    """Closest points of pairs of segments P(s) = p0 + s (p1 - p0), Q(t) = q0 + t (q1 - q0), s, t in [0, 1].

    Arrays broadcast like the inputs: ``s``, ``t`` and ``distance_m`` have their common shape without
    the last axis, ``p`` and ``q`` with it.
    """

    s: np.ndarray
    t: np.ndarray
    p: np.ndarray
    q: np.ndarray
    distance_m: np.ndarray


def _clip01(x: np.ndarray) -> np.ndarray:
    return np.minimum(np.maximum(x, 0.0), 1.0)


@njit(cache=True)
def _clip(x):  # pragma: no cover - compiled
    return 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)  # NaN stays NaN, as with numpy's minimum and maximum


@njit(cache=True)
def _segment_pair(p0, p1, q0, q1):  # pragma: no cover - compiled
    """(s, t) of the closest points of [p0, p1] and [q0, q1] (3-vectors): see ``closest_segment_points``."""
    d1x, d1y, d1z = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    d2x, d2y, d2z = q1[0] - q0[0], q1[1] - q0[1], q1[2] - q0[2]
    rx, ry, rz = p0[0] - q0[0], p0[1] - q0[1], p0[2] - q0[2]
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    b = d1x * d2x + d1y * d2y + d1z * d2z
    c = d1x * rx + d1y * ry + d1z * rz
    f = d2x * rx + d2y * ry + d2z * rz
    a_ok = a > _EPS
    e_ok = e > _EPS
    inv_a = 1.0 / a if a_ok else 0.0
    inv_e = 1.0 / e if e_ok else 0.0
    denom = a * e - b * b
    s = _clip((b * f - c * e) / denom) if denom > _EPS * max(a * e, _EPS) else 0.0
    t = (b * s + f) * inv_e
    # t out of range: clip it and take the best s for that end of Q.
    if t < 0.0:
        s = _clip(-c * inv_a)
    elif t > 1.0:
        s = _clip((b - c) * inv_a)
    t = _clip(t)
    # Degenerate segments (a point): against a segment, the point's projection; two points, 0 and 0.
    # A zero-length first segment has inv_a = 0, so s is already 0 above.
    if not a_ok:
        t = _clip(f * inv_e)
    if not e_ok:
        s = _clip(-c * inv_a)
    return s, t


@njit(cache=True)
def _segments(p0, p1, q0, q1, s, t, p, q, dist):  # pragma: no cover - compiled
    """Each row's pair of segments (rows of (n, 3) arrays) into the (n,) and (n, 3) outputs."""
    for k in range(p0.shape[0]):
        sk, tk = _segment_pair(p0[k], p1[k], q0[k], q1[k])
        s[k], t[k] = sk, tk
        g = 0.0
        for i in range(3):
            p[k, i] = p0[k, i] + sk * (p1[k, i] - p0[k, i])
            q[k, i] = q0[k, i] + tk * (q1[k, i] - q0[k, i])
            g += (p[k, i] - q[k, i]) ** 2
        dist[k] = math.sqrt(g)


def closest_segment_points(p0, p1, q0, q1) -> SegmentPairs:
    """The closest points between segments [p0, p1] and [q0, q1] (arrays of shape (..., 3), broadcast).

    Minimises |P(s) - Q(t)|^2 over the unit square: the unconstrained optimum in s clipped to [0, 1],
    then t for that s, and when t has to be clipped, s again for that t. A segment of zero length is a
    point; parallel segments take s = 0 before the clipping (every s is as good).
    """
    p0, p1, q0, q1 = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (p0, p1, q0, q1)))
    shape = p0.shape[:-1]
    rows = [np.ascontiguousarray(x).reshape(-1, 3) for x in (p0, p1, q0, q1)]
    n = len(rows[0])
    s, t, dist = np.empty(n), np.empty(n), np.empty(n)
    p, q = np.empty((n, 3)), np.empty((n, 3))
    _segments(*rows, s, t, p, q, dist)
    return SegmentPairs(s=s.reshape(shape), t=t.reshape(shape), p=p.reshape(*shape, 3), q=q.reshape(*shape, 3),
                        distance_m=dist.reshape(shape))  # fmt: skip


@dataclass(frozen=True)
class CapsulePairs:
    """Every capsule of one set against every capsule of another: arrays of shape (n_first, n_second).

    ``distance_m`` is the surface distance (negative when they overlap), ``first_point_m`` and
    ``second_point_m`` (n1, n2, 3) the closest points on the two surfaces, ``direction`` (n1, n2, 3) the
    unit vector from the first capsule's axis to the second's (defined through overlap too), ``s`` and
    ``t`` the segment parameters of the closest points of the axes.
    """

    distance_m: np.ndarray
    first_point_m: np.ndarray
    second_point_m: np.ndarray
    direction: np.ndarray
    s: np.ndarray
    t: np.ndarray


@njit(cache=True)
def _capsules(a1, b1, r1, a2, b2, r2, dist, first, second, unit, s, t):  # pragma: no cover - compiled
    """Every capsule (rows of a1, b1, r1) against every other (a2, b2, r2) into the (n1, n2) outputs."""
    for i in range(a1.shape[0]):
        for j in range(a2.shape[0]):
            si, tj = _segment_pair(a1[i], b1[i], a2[j], b2[j])
            s[i, j], t[i, j] = si, tj
            g = 0.0
            for k in range(3):
                pk = a1[i, k] + si * (b1[i, k] - a1[i, k])
                qk = a2[j, k] + tj * (b2[j, k] - a2[j, k])
                first[i, j, k], second[i, j, k] = pk, qk  # the axes' points, moved onto the surfaces below
                g += (qk - pk) ** 2
            norm = math.sqrt(g)
            for k in range(3):
                # Direction from the first axis to the second; coincident axes get an arbitrary but fixed one.
                if norm > _EPS:
                    unit[i, j, k] = (second[i, j, k] - first[i, j, k]) / norm
                else:
                    unit[i, j, k] = 1.0 if k == 2 else 0.0
                first[i, j, k] += unit[i, j, k] * r1[i]
                second[i, j, k] -= unit[i, j, k] * r2[j]
            dist[i, j] = norm - r1[i] - r2[j]


def capsule_pairs(a1, b1, r1, a2, b2, r2) -> CapsulePairs:
    """Surface distances and closest points of capsules (a1, b1, r1) (n1,) against (a2, b2, r2) (n2,)."""
    a1, b1, a2, b2 = (np.ascontiguousarray(x, dtype=float).reshape(-1, 3) for x in (a1, b1, a2, b2))
    r1, r2 = (np.ascontiguousarray(x, dtype=float).reshape(-1) for x in (r1, r2))
    n1, n2 = len(a1), len(a2)
    dist, s, t = np.empty((n1, n2)), np.empty((n1, n2)), np.empty((n1, n2))
    first, second, unit = np.empty((n1, n2, 3)), np.empty((n1, n2, 3)), np.empty((n1, n2, 3))
    _capsules(a1, b1, r1, a2, b2, r2, dist, first, second, unit, s, t)
    return CapsulePairs(distance_m=dist, first_point_m=first, second_point_m=second, direction=unit, s=s, t=t)


def point_segment_distance(points, a, b) -> np.ndarray:
    """Distance of each point (n, 3) to the segment [a, b]."""
    points = np.asarray(points, dtype=float)
    a = np.asarray(a, dtype=float)
    d = np.asarray(b, dtype=float) - a
    dd = float(d @ d)
    t = np.zeros(len(points)) if dd <= _EPS else _clip01((points - a) @ d / dd)
    return np.linalg.norm(points - (a + t[:, None] * d), axis=1)


class ConvexHull:
    """A convex hull of points (a mesh link's vertices) in its own frame, for coal distance queries."""

    def __init__(self, vertices_m):
        import coal

        pts = np.asarray(vertices_m, dtype=float).reshape(-1, 3)
        if len(pts) < 4:
            raise ValueError(f"a convex hull needs at least 4 points, got {len(pts)}")
        vec = coal.StdVec_Vec3s()
        for p in pts:
            vec.append(p)
        self.shape = coal.Convex.convexHull(vec, False, None)
        self._coal = coal
        self._request = coal.DistanceRequest()

    def capsule_distance(self, rotation, translation, a, b, radius_m: float) -> tuple[float, np.ndarray, np.ndarray]:
        """(surface distance, closest point on the capsule, closest point on the hull), world frame.

        The hull stands at (``rotation``, ``translation``) in the world; the capsule is the segment
        [a, b] (world) swept by ``radius_m``. Overlap gives a negative distance.
        """
        coal = self._coal
        a = np.asarray(a, dtype=float)
        b = np.asarray(b, dtype=float)
        axis = b - a
        length = float(np.linalg.norm(axis))
        capsule = coal.Capsule(float(radius_m), length)
        # coal's capsule lies along its z axis, centred: a rotation taking z to the segment's direction.
        z = axis / length if length > _EPS else np.array([0.0, 0.0, 1.0])
        helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        frame = np.column_stack([x, np.cross(z, x), z])
        result = coal.DistanceResult()
        dist = coal.distance(
            capsule, coal.Transform3s(frame, (a + b) / 2),
            self.shape, coal.Transform3s(np.asarray(rotation, float), np.asarray(translation, float)),
            self._request, result,
        )  # fmt: skip
        return float(dist), np.array(result.getNearestPoint1()), np.array(result.getNearestPoint2())


def warm_up() -> None:
    """Compile (or load from numba's cache) the compiled pairs, ahead of the first real query."""
    p = np.zeros((1, 3))
    closest_segment_points(p, p + 1.0, p, p + 1.0)
    capsule_pairs(p, p + 1.0, [0.1], p, p + 1.0, [0.1])


if __name__ == "__main__":  # ./run.sh compiles once after installing
    warm_up()
