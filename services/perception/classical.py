"""The classical detector: apples, shoe soles and task boxes from one registered RGB-D frame, by what
rises above the bench top, how high, how large and of what shape and colour.

Consumes a colour image (H, W, 3) uint8 RGB, its registered depth (H, W) uint16 mm (0: no reading), the
camera's ``CameraInfo`` (intrinsics; ``camera_to_parent``, the optical frame in the world: x right, y
down, z forward) and the cell's ``Layout`` (where the bench top is); produces ``DetectedObject``s with
class, confidence, 2D box (px) and 3D centroid (m, world frame).

Method: every pixel with a depth reading is back-projected through the intrinsics and placed in the
world, and its height above the bench top taken; only pixels over the bench count. Then, class by class
(each class's pixels are a height band; its regions, the band's connected pixels in the image, 8-connected):

* boxes: regions of the band ``box_height_m`` (a box's top is 7-12 cm up; the worker's tray's walls 5
  cm, apples 4, clutter boxes up to 8). A region's top face (``shapes.top_face``) must be a box's:
  its footprint at least ``box_min_width_m`` across (task boxes are 12 cm or more, clutter boxes 8 cm
  at most) and at most ``box_max_length_m`` long, filling ``min_fill`` of its outline in the image
  (the tray's walls are a hollow ring). Its centroid: ``shapes.cuboid_centre`` (the face's mean,
  halfway down to the bench). Confidence: how flat the face is (RMS height about its top against
  ``flat_tolerance_m``) times a colour term, 1 when all its pixels are as pale as cardboard or a plain
  box (saturation up to ``box_max_saturation``; clutter is drawn in other colours) down to 0.4 when none is;
* soles: regions of the band from ``min_height_m`` to ``sole_max_height_m`` (a sole's top is 12 mm up,
  a buffer's walls 24 mm) whose footprint is a sole's (``sole_length_m`` by ``sole_width_m``; the
  bottom rows of a taller object's sides are narrower) and fills ``min_fill`` of its outline. Its
  centroid: ``shapes.flat_centre`` (the top's mean, half the sole's thickness under its median
  height). Confidence: how flat its points lie (RMS against ``flat_tolerance_m``);
* apples, among the pixels not under a box or a sole found (their footprints widened by
  ``footprint_margin_m``): the pixels higher than ``min_height_m`` and lower than the apple's top plus
  ``max_height_margin_m`` (robot links and the worker's arms are mostly higher) and coloured
  (saturation at least ``min_saturation``: the bench and its area markings are pale, the robot's
  fingers grey), in regions (after closing one-pixel gaps; a region's points are its own pixels) of
  ``min_pixels`` or more whose points span no more than ``max_extent_ratio`` apple diameters across
  (a hand resting on the bench is larger). The centroid: the camera sees the near cap of the sphere,
  whose points sit on average 2/3 of a radius in front of the centre along the line of sight; that
  first guess is refined by fitting a sphere of the known radius to the points (Gauss-Newton). The
  confidence: how well the points lie on that sphere (RMS residual against ``fit_tolerance_m``).

Objects have no identity in a picture: ``Tracker`` gives each detection the id of the nearest track
of its class within ``gate_m`` of where it was last seen, or a new id, and forgets tracks unseen for
``forget_s``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from common.layout import Layout
from proto import CameraInfo, DetectedObject
from services.perception.shapes import cuboid_centre, flat_centre, footprint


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
    sole_thickness_m: float = 0.012
    """The shoe sole's thickness (``learned.SHOE_SOLE``), m."""
    sole_max_height_m: float = 0.02
    """A sole's points lie lower than this (its top is 12 mm up; a buffer's walls 24 mm), m."""
    sole_length_m: tuple[float, float] = (0.22, 0.32)
    """Length of a sole's footprint (285 mm; the points' rectangle is about a pixel, 1 cm, shorter), m."""
    sole_width_m: tuple[float, float] = (0.06, 0.145)
    """Width of a sole's footprint (105 mm at the ball), m."""
    box_height_m: tuple[float, float] = (0.055, 0.14)
    """Height of a task box's top above the bench (7-12 cm; the tray's walls 5 cm, clutter up to 8), m."""
    box_min_width_m: float = 0.1
    """The shorter side of a box's top face's footprint (12 cm or more; clutter boxes 8 cm at most), m."""
    box_max_length_m: float = 0.25
    """The longer side of it (20 cm at most), m."""
    box_max_saturation: float = 0.5
    """HSV saturation (0-1) of a box's pixels: cardboard and plain colours are pale (0.1-0.4 under the
    cell's lights, whose tint moves their hue anywhere, so hue says nothing); clutter is often vivid."""
    top_tolerance_m: float = 0.008
    """A box's points within this of its top are its top face (``shapes.top_face``), m."""
    min_fill: float = 0.6
    """Least share of its outline (its convex hull in the image) a box's top face or a sole's region fills."""
    flat_tolerance_m: float = 0.005
    """RMS height of a box's top face or a sole's points about their median at which the flatness term is 0.5, m."""
    min_region_pixels: int = 15
    """Smallest region that may be a box's top face or a sole, px (the smallest box's top is about 80 px)."""
    footprint_margin_m: float = 0.015
    """Apples are not sought within this of a box's or a sole's footprint, m."""

    def __post_init__(self) -> None:
        if not (self.radius_m > 0 and self.min_height_m >= 0 and self.max_height_margin_m >= 0):
            raise ValueError("radius_m must be > 0, min_height_m and max_height_margin_m >= 0")
        if not (0 <= self.min_saturation <= 1 and self.min_pixels >= 1 and self.max_extent_ratio > 0
                and self.fit_tolerance_m > 0):  # fmt: skip
            raise ValueError("min_saturation in [0, 1], min_pixels >= 1, max_extent_ratio and fit_tolerance_m > 0")
        for name in ("sole_length_m", "sole_width_m", "box_height_m"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"{name} must be a range (low, high) with 0 <= low <= high, got {(lo, hi)}")
        if not (self.sole_max_height_m > self.min_height_m and self.top_tolerance_m > 0 and self.flat_tolerance_m > 0
                and 0 <= self.min_fill <= 1 and self.min_region_pixels >= 3 and self.footprint_margin_m >= 0
                and 0 <= self.box_max_saturation <= 1):  # fmt: skip
            raise ValueError("sole_max_height_m must be above min_height_m, top_tolerance_m and flat_tolerance_m above 0, "
                             "min_fill and box_max_saturation in [0, 1], min_region_pixels at least 3, footprint_margin_m "
                             "at least 0")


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


def image_fill(rows: np.ndarray, cols: np.ndarray) -> float:
    """The share of its convex hull in the image that a region of pixels (their rows and columns) fills:
    its pixels over the hull of their centres grown by half a pixel all round (area + perimeter / 2 + 1)."""
    pts = np.stack([cols, rows], axis=1).astype(np.float32)
    hull = cv2.convexHull(pts)
    area = cv2.contourArea(hull) + cv2.arcLength(hull, True) / 2 + 1
    return float(min(1.0, len(rows) / area))


def flatness(rms_m: float, tolerance_m: float) -> float:
    """1 for points in one plane, 0.5 when their RMS height about it is ``tolerance_m``."""
    return float(1.0 / (1.0 + (rms_m / tolerance_m) ** 2))


@dataclass
class _Frame:
    """One frame's back-projection."""

    world: np.ndarray
    """(H, W, 3) m."""
    height: np.ndarray
    """(H, W) above the bench top, m."""
    over: np.ndarray
    """(H, W) bool: a reading, over the bench."""
    hsv: np.ndarray
    """(H, W, 3) uint8, OpenCV's HSV (hue in 2-degree steps)."""
    pixel_m: np.ndarray
    """(H, W) the side of each pixel's footprint where it lands (depth / focal length), m."""


class ClassicalDetector:
    """Apples, shoe soles and task boxes in one RGB-D frame (see the module's doc); ``detect`` returns
    them without ids (-1)."""

    name = "classical"

    def __init__(self, layout: Layout, config: ClassicalConfig | None = None):
        self.layout = layout
        self.config = config or ClassicalConfig()

    def _frame(self, rgb: np.ndarray, depth_mm: np.ndarray, info: CameraInfo) -> _Frame:
        lay = self.layout
        world, valid = back_project(depth_mm, info)
        (bx, by), (sx, sy) = lay.bench_centre_xy_m, lay.bench_size_m[:2]
        height = world[..., 2] - lay.table_height_m
        over = valid & (np.abs(world[..., 0] - bx) <= sx / 2) & (np.abs(world[..., 1] - by) <= sy / 2)
        hsv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2HSV)
        return _Frame(world, height, over, hsv, depth_mm / 1000.0 / info.fx_px)

    def _apple_mask(self, f: _Frame) -> np.ndarray:
        cfg = self.config
        band = (f.height >= cfg.min_height_m) & (f.height <= 2 * cfg.radius_m + cfg.max_height_margin_m)
        return f.over & band & (f.hsv[..., 1] >= cfg.min_saturation * 255)

    def detect(self, rgb: np.ndarray, depth_mm: np.ndarray, info: CameraInfo) -> list[DetectedObject]:
        if rgb.shape[:2] != depth_mm.shape:
            raise ValueError(f"colour {rgb.shape[:2]} and depth {depth_mm.shape} images must be registered")
        f = self._frame(rgb, depth_mm, info)
        eye = np.asarray(info.camera_to_parent.position_m, float)
        flat = self._boxes(f, eye) + self._soles(f, eye)
        under = np.zeros(depth_mm.shape, bool)
        for _, rect in flat:
            under |= _inside(f.world, rect, self.config.footprint_margin_m)
        apples = self._apples(f, self._apple_mask(f) & ~under, eye)
        return [o for o, _ in flat] + apples

    def _regions(self, mask: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """The (rows, cols) of each 8-connected region of ``mask`` with ``min_region_pixels`` or more."""
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        return [np.nonzero(labels == k) for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= self.config.min_region_pixels]

    def _boxes(self, f: _Frame, eye: np.ndarray) -> list[tuple[DetectedObject, tuple]]:
        cfg, table = self.config, self.layout.table_height_m
        lo, hi = cfg.box_height_m
        out = []
        for rows, cols in self._regions(f.over & (f.height >= lo) & (f.height <= hi + cfg.top_tolerance_m)):
            pts = f.world[rows, cols]
            centre, face, tall = cuboid_centre(pts, table, cfg.top_tolerance_m, eye)
            if face.sum() < cfg.min_region_pixels or not lo <= tall <= hi:
                continue
            fp = footprint(pts[face])
            grow = float(np.median(f.pixel_m[rows[face], cols[face]]))  # the points' rectangle misses half a pixel each side
            length, width = fp.length_m + grow, fp.width_m + grow
            if width < cfg.box_min_width_m or length > cfg.box_max_length_m or image_fill(rows[face], cols[face]) < cfg.min_fill:
                continue
            rms = float(np.sqrt(np.mean((pts[face, 2] - (table + tall)) ** 2)))
            box_like = float(np.mean(f.hsv[rows[face], cols[face], 1] <= cfg.box_max_saturation * 255))
            confidence = flatness(rms, cfg.flat_tolerance_m) * (0.4 + 0.6 * box_like)
            rect = (fp.centre_xy_m, (length / 2, width / 2), fp.yaw_rad, table + tall)
            out.append((_object("box", confidence, rows, cols, centre, (length, width, tall)), rect))
        return out

    def _soles(self, f: _Frame, eye: np.ndarray) -> list[tuple[DetectedObject, tuple]]:
        cfg, table = self.config, self.layout.table_height_m
        out = []
        for rows, cols in self._regions(f.over & (f.height >= cfg.min_height_m) & (f.height <= cfg.sole_max_height_m)):
            pts = f.world[rows, cols]
            fp = footprint(pts)
            grow = float(np.median(f.pixel_m[rows, cols]))
            length, width = fp.length_m + grow, fp.width_m + grow
            if not (cfg.sole_length_m[0] <= length <= cfg.sole_length_m[1] and cfg.sole_width_m[0] <= width <= cfg.sole_width_m[1]):
                continue
            if image_fill(rows, cols) < cfg.min_fill:
                continue
            centre, rms = flat_centre(pts, cfg.sole_thickness_m, eye)
            rect = (fp.centre_xy_m, (length / 2, width / 2), fp.yaw_rad, table + cfg.sole_max_height_m)
            out.append((_object("shoe_sole", flatness(rms, cfg.flat_tolerance_m), rows, cols, centre,
                                (length, width, cfg.sole_thickness_m)), rect))  # fmt: skip
        return out

    def _apples(self, f: _Frame, mask: np.ndarray, eye: np.ndarray) -> list[DetectedObject]:
        cfg = self.config
        closed = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((2, 2), np.uint8))
        closed &= (f.pixel_m > 0).astype(np.uint8)  # every pixel with a reading may join a region's pieces
        n, labels, stats, _ = cv2.connectedComponentsWithStats(closed, connectivity=8)
        out = []
        for k in range(1, n):
            if stats[k, cv2.CC_STAT_AREA] < cfg.min_pixels:
                continue
            # The closing only joins a region's pieces: its points and box are its own pixels (a 2 x 2
            # closing also shifts a region by a pixel, and would bring in bench points beside it).
            rows, cols = np.nonzero((labels == k) & mask)
            if len(rows) < cfg.min_pixels:
                continue
            pts = f.world[rows, cols]
            spread = np.ptp(pts[:, :2], axis=0).max()
            if spread > cfg.max_extent_ratio * 2 * cfg.radius_m:
                continue
            centre, rms = fit_sphere(pts, cfg.radius_m, eye)
            out.append(_object("apple", float(1.0 / (1.0 + (rms / cfg.fit_tolerance_m) ** 2)), rows, cols, centre,
                               (2 * cfg.radius_m,) * 3))  # fmt: skip
        return out


def _object(class_name: str, confidence: float, rows: np.ndarray, cols: np.ndarray, centre: np.ndarray,
            size_m: tuple[float, float, float]) -> DetectedObject:
    return DetectedObject(object_id=-1, class_name=class_name, confidence=float(confidence),
                          box_px=(float(cols.min()), float(rows.min()), float(cols.max() + 1), float(rows.max() + 1)),
                          centroid_m=tuple(float(v) for v in centre), size_m=tuple(float(v) for v in size_m))  # fmt: skip


def _inside(world: np.ndarray, rect: tuple, margin_m: float) -> np.ndarray:
    """(H, W) bool: the points over a footprint ((x, y) centre, half sides, yaw, top z) widened by
    ``margin_m`` and no higher than its top plus ``margin_m``."""
    (cx, cy), (hx, hy), yaw, top = rect
    dx, dy = world[..., 0] - cx, world[..., 1] - cy
    c, s = np.cos(yaw), np.sin(yaw)
    along, across = dx * c + dy * s, -dx * s + dy * c
    return (np.abs(along) <= hx + margin_m) & (np.abs(across) <= hy + margin_m) & (world[..., 2] <= top + margin_m)


class Tracker:
    """Stable ids for detections across frames: the nearest track of the same class within ``gate_m``."""

    def __init__(self, gate_m: float = 0.05, forget_s: float = 1.0):
        self.gate_m = gate_m
        self.forget_s = forget_s
        self._tracks: dict[int, tuple[np.ndarray, float, str]] = {}
        self._next = 0

    def assign(self, objects: list[DetectedObject], time_s: float) -> list[DetectedObject]:
        """The same detections, each with an id; tracks unseen for ``forget_s`` are dropped first."""
        self._tracks = {i: tr for i, tr in self._tracks.items() if time_s - tr[1] <= self.forget_s}
        free = dict(self._tracks)
        pairs = []
        for j, o in enumerate(objects):
            c = np.asarray(o.centroid_m, float)
            for i, (p, _, cls) in free.items():
                d = float(np.linalg.norm(c - p))
                if d <= self.gate_m and cls == o.class_name:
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
            self._tracks[ids[j]] = (np.asarray(o.centroid_m, float), time_s, o.class_name)
            out.append(DetectedObject(object_id=ids[j], class_name=o.class_name, confidence=o.confidence,
                                      box_px=o.box_px, centroid_m=o.centroid_m, size_m=o.size_m))  # fmt: skip
        return out
