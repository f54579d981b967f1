"""Centroid rules of the shapes that are not spheres: one detected region's depth points (N, 3), world
frame, m, in; the object's 3D centre (and what the rule measured of it) out. Both detectors use them.

* ``flat`` (a shoe sole lying on the bench): the camera sees its top surface (the region's points
  near its top, ``top_face``, within the sole's thickness); the centre is the mean of the top points
  across (x, y) and their median height lowered by half the sole's known thickness (``flat_centre``).
* ``cuboid`` (a box standing on the bench): its top face is the region's points within ``tolerance_m``
  of its top (the median of its highest points, ``top_face``); the centre is the mean of the face's
  points across and, in height, halfway between that top and the bench top: the box's height is
  taken as its top's height above the bench, and the centre lies half of it down (``cuboid_centre``).
  The side faces the camera sees lie lower than the top by more than ``tolerance_m`` but for a row of
  pixels, so they do not pull the centre towards the camera.

Each mean across weighs a point by the area of the surface its pixel covers, which grows with the
square of its distance from the camera (``eye_m``): a plain mean of the pixels leans to the face's
near part, sampled more densely (4-5 mm towards the camera for a sole at the cell's camera).

The sphere's rule (a sphere of the class's radius fitted to the near cap) is ``classical.fit_sphere``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Footprint:
    """A region's points seen from above: the smallest rectangle around them (x, y), m."""

    centre_xy_m: tuple[float, float]
    length_m: float
    """Its longer side."""
    width_m: float
    """Its shorter side."""
    yaw_rad: float
    """The direction of the longer side, in [0, pi)."""


def footprint(points: np.ndarray) -> Footprint:
    """The smallest rectangle around the (x, y) of ``points`` (N, 3), N >= 1 (``cv2.minAreaRect``). Pixel
    centres sample a surface, so it is about one pixel's footprint smaller than the surface."""
    (cx, cy), (a, b), angle = cv2.minAreaRect(np.ascontiguousarray(points[:, :2], dtype=np.float32))
    yaw = np.deg2rad(angle) + (0.0 if a >= b else np.pi / 2)
    return Footprint((float(cx), float(cy)), float(max(a, b)), float(min(a, b)), float(yaw % np.pi))


def surface_mean_xy(points: np.ndarray, eye_m: np.ndarray) -> np.ndarray:
    """The (x, y) mean (2,) of the surface that ``points`` (N, 3) sample, each weighed by the area its
    pixel covers there (the square of its distance from ``eye_m``)."""
    w = ((points - eye_m) ** 2).sum(axis=1)
    return (points[:, :2] * w[:, None]).sum(axis=0) / w.sum()


def flat_centre(points: np.ndarray, thickness_m: float, eye_m: np.ndarray) -> tuple[np.ndarray, float]:
    """The centre (3,) of a slab ``thickness_m`` thick from the points (N, 3) of its region seen from
    ``eye_m`` (its top surface: ``top_face`` within the thickness), and their RMS height about their
    median (how flat they lie), m."""
    face, _ = top_face(points, thickness_m)
    z = np.median(points[face, 2])
    x, y = surface_mean_xy(points[face], eye_m)
    centre = np.array([x, y, z - thickness_m / 2])
    return centre, float(np.sqrt(np.mean((points[:, 2] - z) ** 2)))


MIN_TOP_TOLERANCE_M = 0.003


def top_face(points: np.ndarray, tolerance_m: float) -> tuple[np.ndarray, float]:
    """The (N,) mask of ``points`` (N, 3) on their top face and its height (m, world z): the top is the
    median of the points within ``tolerance_m`` under the 90th percentile of their heights (a few higher
    pixels, a finger or an apple's edge over the box, do not raise it); the face, the points within
    three standard deviations of the depth noise of it (estimated from those points' median absolute
    deviation), at least ``MIN_TOP_TOLERANCE_M`` and at most ``tolerance_m``. The tighter the band, the
    fewer pixels of the side the camera sees just under the top's edge it holds (each pulls the centre
    towards the camera)."""
    z = points[:, 2]
    high = z >= np.percentile(z, 90) - tolerance_m
    top = float(np.median(z[high]))
    near = np.abs(z - top) <= tolerance_m
    sigma = 1.4826 * float(np.median(np.abs(z[near] - top)))
    return np.abs(z - top) <= float(np.clip(3 * sigma, MIN_TOP_TOLERANCE_M, tolerance_m)), top


def cuboid_centre(points: np.ndarray, table_height_m: float, tolerance_m: float, eye_m: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, float]:
    """The centre (3,) of a box standing on the bench (top at ``table_height_m``) from its region's points
    (N, 3) seen from ``eye_m``, the mask (N,) of its top face's points, and its height above the bench (m)."""
    face, top = top_face(points, tolerance_m)
    xy = surface_mean_xy(points[face], eye_m)
    return np.array([xy[0], xy[1], (top + table_height_m) / 2]), face, top - table_height_m
