"""Distances between capsules (analytic, vectorised) and between a capsule and a convex hull (coal).

Consumes segment end points (m, any common frame) and radii; produces surface distances (m, negative
when the shapes overlap: minus the depth along the line between the segments) and the closest points
on each surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", x, y)


def closest_segment_points(p0, p1, q0, q1) -> SegmentPairs:
    """The closest points between segments [p0, p1] and [q0, q1] (arrays of shape (..., 3), broadcast).

    Minimises |P(s) - Q(t)|^2 over the unit square: the unconstrained optimum in s clipped to [0, 1],
    then t for that s, and when t has to be clipped, s again for that t. A segment of zero length is a
    point; parallel segments take s = 0 before the clipping (every s is as good).
    """
    p0, p1, q0, q1 = (np.asarray(x, dtype=float) for x in (p0, p1, q0, q1))
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = _dot(d1, d1)
    e = _dot(d2, d2)
    b = _dot(d1, d2)
    c = _dot(d1, r)
    f = _dot(d2, r)
    a_ok = a > _EPS
    e_ok = e > _EPS
    inv_a = np.where(a_ok, 1.0 / np.where(a_ok, a, 1.0), 0.0)
    inv_e = np.where(e_ok, 1.0 / np.where(e_ok, e, 1.0), 0.0)
    denom = a * e - b * b
    general = denom > _EPS * np.maximum(a * e, _EPS)
    s = np.where(general, _clip01((b * f - c * e) / np.where(general, denom, 1.0)), 0.0)
    t = (b * s + f) * inv_e
    # t out of range: clip it and take the best s for that end of Q.
    s = np.where(t < 0.0, _clip01(-c * inv_a), np.where(t > 1.0, _clip01((b - c) * inv_a), s))
    t = _clip01(t)
    # Degenerate segments (a point): against a segment, the point's projection; two points, 0 and 0.
    # A zero-length first segment has inv_a = 0, so s is already 0 above.
    t = np.where(a_ok, t, _clip01(f * inv_e))
    s = np.where(e_ok, s, _clip01(-c * inv_a))
    p = p0 + s[..., None] * d1
    q = q0 + t[..., None] * d2
    gap = p - q
    return SegmentPairs(s=s, t=t, p=p, q=q, distance_m=np.sqrt(_dot(gap, gap)))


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


def capsule_pairs(a1, b1, r1, a2, b2, r2) -> CapsulePairs:
    """Surface distances and closest points of capsules (a1, b1, r1) (n1,) against (a2, b2, r2) (n2,)."""
    a1, b1, a2, b2 = (np.asarray(x, dtype=float) for x in (a1, b1, a2, b2))
    r1 = np.asarray(r1, dtype=float)
    r2 = np.asarray(r2, dtype=float)
    seg = closest_segment_points(a1[:, None, :], b1[:, None, :], a2[None, :, :], b2[None, :, :])
    gap = seg.q - seg.p
    norm = seg.distance_m
    # Direction from the first axis to the second; coincident axes get an arbitrary but fixed one.
    unit = np.where(norm[..., None] > _EPS, gap / np.maximum(norm, _EPS)[..., None], np.array([0.0, 0.0, 1.0]))
    r1b = r1[:, None]
    r2b = r2[None, :]
    return CapsulePairs(
        distance_m=norm - r1b - r2b,
        first_point_m=seg.p + unit * r1b[..., None],
        second_point_m=seg.q - unit * r2b[..., None],
        direction=unit,
        s=seg.s,
        t=seg.t,
    )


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
