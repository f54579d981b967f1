"""Capsule and hull distances (``common.geometry``) against brute-force sampling."""

from __future__ import annotations

import numpy as np
import pytest

from common.geometry import ConvexHull, capsule_pairs, closest_segment_points, point_segment_distance

GRID = np.linspace(0.0, 1.0, 401)


def brute_segment_distance(p0, p1, q0, q1) -> float:
    """The smallest distance between 401 x 401 points spread along the two segments."""
    p = p0 + GRID[:, None] * (p1 - p0)
    q = q0 + GRID[:, None] * (q1 - q0)
    return float(np.min(np.linalg.norm(p[:, None, :] - q[None, :, :], axis=2)))


def random_segments(rng: np.random.Generator, n: int):
    """Segments of every kind: general, parallel, collinear, crossing, and of zero length."""
    cases = []
    for k in range(n):
        p0, p1, q0, q1 = rng.normal(size=(4, 3))
        kind = k % 6
        if kind == 1:  # parallel
            q1 = q0 + (p1 - p0) * rng.uniform(-2, 2)
        elif kind == 2:  # collinear, overlapping or not
            q0, q1 = p0 + (p1 - p0) * rng.uniform(-1, 2), p0 + (p1 - p0) * rng.uniform(-1, 2)
        elif kind == 3:  # the first a point
            p1 = p0.copy()
        elif kind == 4:  # both points
            p1, q1 = p0.copy(), q0.copy()
        elif kind == 5:  # crossing: they meet at a point inside both
            m = p0 + 0.3 * (p1 - p0)
            q1 = m + (m - q0) * rng.uniform(0.2, 1.5)
        cases.append((p0, p1, q0, q1))
    return cases


def test_segment_distances_match_brute_force_sampling_in_every_configuration():
    rng = np.random.default_rng(1)
    for p0, p1, q0, q1 in random_segments(rng, 120):
        got = closest_segment_points(p0, p1, q0, q1)
        brute = brute_segment_distance(p0, p1, q0, q1)
        spacing = (np.linalg.norm(p1 - p0) + np.linalg.norm(q1 - q0)) / 400
        # Never above what sampling finds, and at most the sampling's resolution below it.
        assert float(got.distance_m) <= brute + 1e-9
        assert float(got.distance_m) >= brute - spacing - 1e-9
        # The points returned lie on the segments at the parameters returned and are that far apart.
        assert 0 <= got.s <= 1 and 0 <= got.t <= 1
        np.testing.assert_allclose(got.p, p0 + got.s * (p1 - p0), atol=1e-12)
        np.testing.assert_allclose(got.q, q0 + got.t * (q1 - q0), atol=1e-12)
        assert np.isclose(np.linalg.norm(got.p - got.q), got.distance_m)


def test_capsule_pairs_give_surface_distances_and_points_on_both_surfaces():
    rng = np.random.default_rng(2)
    a1, b1 = rng.normal(size=(2, 5, 3))
    a2, b2 = rng.normal(size=(2, 7, 3)) + np.array([1.5, 0, 0])
    r1 = rng.uniform(0.0, 0.2, 5)
    r2 = rng.uniform(0.0, 0.2, 7)
    pairs = capsule_pairs(a1, b1, r1, a2, b2, r2)
    assert pairs.distance_m.shape == (5, 7)
    for i in range(5):
        for j in range(7):
            axis = brute_segment_distance(a1[i], b1[i], a2[j], b2[j])
            assert pairs.distance_m[i, j] == pytest.approx(axis - r1[i] - r2[j], abs=0.02)
            p, q = pairs.first_point_m[i, j], pairs.second_point_m[i, j]
            # Each point is on its capsule's surface; apart by the distance when the capsules do not touch.
            assert point_segment_distance(p[None], a1[i], b1[i])[0] == pytest.approx(r1[i], abs=1e-9)
            assert point_segment_distance(q[None], a2[j], b2[j])[0] == pytest.approx(r2[j], abs=1e-9)
            if pairs.distance_m[i, j] > 0:
                assert np.linalg.norm(q - p) == pytest.approx(pairs.distance_m[i, j], abs=1e-9)
            assert np.linalg.norm(pairs.direction[i, j]) == pytest.approx(1.0)


def test_overlapping_capsules_have_a_negative_distance():
    pairs = capsule_pairs([[0, 0, 0]], [[1, 0, 0]], [0.1], [[0.5, 0.15, -1]], [[0.5, 0.15, 1]], [0.1])
    assert pairs.distance_m[0, 0] == pytest.approx(0.15 - 0.2)


def _box_point_distance(points: np.ndarray, half: np.ndarray) -> np.ndarray:
    outside = np.maximum(np.abs(points) - half, 0.0)
    return np.linalg.norm(outside, axis=1)


def test_convex_hull_distance_matches_sampling_of_the_capsule_axis():
    half = np.array([0.1, 0.05, 0.2])
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * half
    hull = ConvexHull(corners)
    rng = np.random.default_rng(3)
    angle = 0.4
    rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    pos = np.array([0.3, -0.2, 0.5])
    for _ in range(20):
        a, b = pos + rng.normal(scale=0.6, size=(2, 3))
        radius = 0.03
        samples = a + GRID[:, None] * (b - a)
        local = (samples - pos) @ rot  # into the box's frame
        brute = float(np.min(_box_point_distance(local, half))) - radius
        d, p_capsule, p_hull = hull.capsule_distance(rot, pos, a, b, radius)
        if brute > 0.01:  # coal's nearest points are exact when apart
            assert d == pytest.approx(brute, abs=2e-3)
            assert np.linalg.norm(p_capsule - p_hull) == pytest.approx(d, abs=1e-6)
        else:
            assert d <= 0.01
