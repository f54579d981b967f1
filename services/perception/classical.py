"""The classical detector: apples from one registered RGB-D frame, by what rises above the bench top.

Consumes a colour image (H, W, 3) uint8 RGB, its registered depth (H, W) uint16 mm (0: no reading), the
camera's ``CameraInfo`` (intrinsics; ``camera_to_parent``, the optical frame in the world: x right, y
down, z forward) and the cell's ``Layout`` (where the bench top is); produces ``DetectedObject``s with
class, confidence, 2D box (px) and 3D centroid (m, world frame).

Method:

1. every pixel with a depth reading back-projected through the intrinsics and placed in the world;
2. the pixels over the bench top, higher than ``min_height_m`` and lower than the largest object plus
   ``max_height_margin_m`` (an apple is 4 cm tall: robot links and the worker's arms are mostly higher)
   and coloured (saturation at least ``min_saturation``: the bench and its area markings are pale, the
   robot's fingers grey);
3. their connected regions in the image (8-connected, after closing one-pixel gaps; a region's points
   are its own pixels of step 2), each kept if it has ``min_pixels`` or more and its points span no
   more than ``max_extent_ratio`` apple diameters across (a hand resting on the bench is larger);
4. the centroid: the camera sees the near cap of the sphere, whose points sit on average 2/3 of a
   radius in front of the centre along the line of sight; that first guess is refined by fitting a
   sphere of the known radius to the points (Gauss-Newton);
5. the confidence: how well the points lie on that sphere (RMS residual against ``fit_tolerance_m``).

Objects have no identity in a picture: ``Tracker`` gives each detection the id of the nearest track
within ``gate_m`` of where it was last seen, or a new id, and forgets tracks unseen for ``forget_s``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from common.layout import Layout
from proto import CameraInfo, DetectedObject


@dataclass
class ClassicalConfig:
    radius_m: float = 0.02
    """The apple's radius (the twin's apples are 4 cm across), m."""
    min_height_m: float = 0.006
    """Points lower than this above the bench top are the bench (depth noise, area markings), m."""
    max_height_margin_m: float = 0.015
    """Points higher than an apple's top by more than this are something else (a link, a forearm), m."""
    min_saturation: float = 0.3
    """HSV saturation (0-1) a pixel needs: apples are red, orange or green; the bench and markings pale."""
    min_pixels: int = 4
    """Smallest region kept, px (a 4 cm apple at 2.3 m is about 4 px across at 320 x 240)."""
    max_extent_ratio: float = 1.6
    """A region whose points span more than this many apple diameters is not one apple."""
    fit_tolerance_m: float = 0.004
    """RMS distance of the points from the fitted sphere's surface at which the confidence is 0.5, m."""

    def __post_init__(self) -> None:
        if not (self.radius_m > 0 and self.min_height_m >= 0 and self.max_height_margin_m >= 0):
            raise ValueError("radius_m must be > 0, min_height_m and max_height_margin_m >= 0")
        if not (0 <= self.min_saturation <= 1 and self.min_pixels >= 1 and self.max_extent_ratio > 0
                and self.fit_tolerance_m > 0):  # fmt: skip
            raise ValueError("min_saturation in [0, 1], min_pixels >= 1, max_extent_ratio and fit_tolerance_m > 0")


def back_project(depth_mm: np.ndarray, info: CameraInfo) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) world points (m) of every pixel and the (H, W) bool mask of pixels with a reading."""
    h, w = depth_mm.shape
    z = depth_mm.astype(np.float64) / 1000.0
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    cam = np.stack([(u - info.cx_px) * z / info.fx_px, (v - info.cy_px) * z / info.fy_px, z], axis=-1)
    pose = info.camera_to_parent
    rot = Rotation.from_quat(pose.orientation_xyzw).as_matrix()
    return cam @ rot.T + np.asarray(pose.position_m, float), depth_mm > 0


def fit_sphere(points: np.ndarray, radius_m: float, eye_m: np.ndarray, iterations: int = 8) -> tuple[np.ndarray, float]:
    """Centre (3,) of the sphere of radius ``radius_m`` through ``points`` (N, 3) seen from ``eye_m``, and
    the RMS residual (m). Starts 2/3 of a radius behind the points' mean along the line of sight."""
    mean = points.mean(axis=0)
    ray = mean - eye_m
    c = mean + (2.0 / 3.0) * radius_m * ray / np.linalg.norm(ray)
    for _ in range(iterations):
        d = points - c
        n = np.linalg.norm(d, axis=1)
        ok = n > 1e-9
        if ok.sum() < 3:
            break
        r = n[ok] - radius_m
        jac = -d[ok] / n[ok, None]
        step, *_ = np.linalg.lstsq(jac, -r, rcond=None)
        c = c + step
        if np.linalg.norm(step) < 1e-5:
            break
    residual = np.linalg.norm(points - c, axis=1) - radius_m
    return c, float(np.sqrt(np.mean(residual**2)))


class ClassicalDetector:
    """Apples in one RGB-D frame (see the module's doc); ``detect`` returns them without ids (-1)."""

    name = "classical"

    def __init__(self, layout: Layout, config: ClassicalConfig | None = None):
        self.layout = layout
        self.config = config or ClassicalConfig()

    def candidates(self, rgb: np.ndarray, depth_mm: np.ndarray, info: CameraInfo) -> tuple[np.ndarray, np.ndarray]:
        """The (H, W) bool mask of object pixels and the (H, W, 3) world points."""
        cfg, lay = self.config, self.layout
        world, valid = back_project(depth_mm, info)
        (bx, by), (sx, sy) = lay.bench_centre_xy_m, lay.bench_size_m[:2]
        height = world[..., 2] - lay.table_height_m
        over = valid & (np.abs(world[..., 0] - bx) <= sx / 2) & (np.abs(world[..., 1] - by) <= sy / 2)
        band = (height >= cfg.min_height_m) & (height <= 2 * cfg.radius_m + cfg.max_height_margin_m)
        hsv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2HSV)
        coloured = hsv[..., 1] >= cfg.min_saturation * 255
        return over & band & coloured, world

    def detect(self, rgb: np.ndarray, depth_mm: np.ndarray, info: CameraInfo) -> list[DetectedObject]:
        if rgb.shape[:2] != depth_mm.shape:
            raise ValueError(f"colour {rgb.shape[:2]} and depth {depth_mm.shape} images must be registered")
        cfg = self.config
        mask, world = self.candidates(rgb, depth_mm, info)
        closed = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((2, 2), np.uint8))
        closed &= (depth_mm > 0).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(closed, connectivity=8)
        eye = np.asarray(info.camera_to_parent.position_m, float)
        out = []
        for k in range(1, n):
            if stats[k, cv2.CC_STAT_AREA] < cfg.min_pixels:
                continue
            # The closing only joins a region's pieces: its points and box are its own pixels (a 2 x 2
            # closing also shifts a region by a pixel, and would bring in bench points beside it).
            rows, cols = np.nonzero((labels == k) & mask)
            if len(rows) < cfg.min_pixels:
                continue
            pts = world[rows, cols]
            spread = np.ptp(pts[:, :2], axis=0).max()
            if spread > cfg.max_extent_ratio * 2 * cfg.radius_m:
                continue
            centre, rms = fit_sphere(pts, cfg.radius_m, eye)
            confidence = float(1.0 / (1.0 + (rms / cfg.fit_tolerance_m) ** 2))
            box = (float(cols.min()), float(rows.min()), float(cols.max() + 1), float(rows.max() + 1))
            out.append(DetectedObject(
                object_id=-1, class_name="apple", confidence=confidence, box_px=box,
                centroid_m=tuple(float(v) for v in centre), size_m=(2 * cfg.radius_m,) * 3,
            ))  # fmt: skip
        return out


class Tracker:
    """Stable ids for detections of one class across frames: nearest track within ``gate_m``."""

    def __init__(self, gate_m: float = 0.05, forget_s: float = 1.0):
        self.gate_m = gate_m
        self.forget_s = forget_s
        self._tracks: dict[int, tuple[np.ndarray, float]] = {}
        self._next = 0

    def assign(self, objects: list[DetectedObject], time_s: float) -> list[DetectedObject]:
        """The same detections, each with an id; tracks unseen for ``forget_s`` are dropped first."""
        self._tracks = {i: tr for i, tr in self._tracks.items() if time_s - tr[1] <= self.forget_s}
        free = dict(self._tracks)
        pairs = []
        for j, o in enumerate(objects):
            c = np.asarray(o.centroid_m, float)
            for i, (p, _) in free.items():
                d = float(np.linalg.norm(c - p))
                if d <= self.gate_m:
                    pairs.append((d, j, i))
        pairs.sort()
        ids: dict[int, int] = {}
        used: set[int] = set()
        for _, j, i in pairs:
            if j in ids or i in used:
                continue
            ids[j] = i
            used.add(i)
        out = []
        for j, o in enumerate(objects):
            if j not in ids:
                ids[j] = self._next
                self._next += 1
            self._tracks[ids[j]] = (np.asarray(o.centroid_m, float), time_s)
            out.append(DetectedObject(object_id=ids[j], class_name=o.class_name, confidence=o.confidence,
                                      box_px=o.box_px, centroid_m=o.centroid_m, size_m=o.size_m))  # fmt: skip
        return out
