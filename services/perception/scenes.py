"""Randomised twin scenes for the perception detectors: a split, a seed and scene indices in; RGB-D
frames rendered by SAPIEN and labelled from its segmentation out, as one ``.npz`` (``hrcell perception
dataset``).

A scene is the ``picking-v1`` cell with Baxter, seen by the cell's camera (the twin's ``camera`` of a
deploy file, ``--camera-from``), with what a split's ``Randomisation`` draws: the lights (ambient,
directional and point: intensity, direction, colour), the objects of the classes asked for (``PLACERS``:
apples on the bench, in the robot's buffers or the worker's tray; shoe soles lying flat in the task
areas; the task's parts boxes standing on the bench; each at any yaw, in colours around their class's),
clutter (small boxes of other colours on the bench, the worker's arms reaching over it, the robot's
arms away from home), the camera's pose (a shift of a few cm and a tilt of a few degrees) and depth
noise. The labels come from the renderer's instance ids: each object's pixels, its box and the mean of
its pixels; its true 3D centre (a sole's: the centroid of its outline's area, half its thickness up; a
box's: the middle of the cuboid) comes from the scene.

What tells a task box from clutter: a task box is one of ``box_sizes_m`` (at least 12 cm a side, 7-12
cm tall) in a cardboard or plain colour (``box_colours``); a clutter box is at most ``2 *
box_half_size_m[1]`` (8 cm) along every side and its colour is drawn at least ``clutter_colour_gap``
away (per channel) from every task box's colour.

Splits (``SPLITS``) differ by seed and, for ``heldout``, by range: its lighting, camera jitter, depth
noise and clutter reach outside the training ranges, its worker is another person and the colours of
its apples, soles and boxes vary more. Scene ``i`` of a split is drawn from
``numpy.random.default_rng([split seed, seed, i])``, so a scene is the same however many are rendered
around it; the cell is rebuilt every ``SCENES_PER_BUILD`` scenes with another worker and other clutter
box sizes (the task boxes' sizes are the split's ``box_sizes_m``).

File format ``FORMAT`` (``save_scenes`` / ``load_scenes``), N scenes of H x W px, M objects:

* ``rgb`` uint8 (N, H, W, 3); ``depth_mm`` uint16 (N, H, W), 0 where there is no reading;
* ``intrinsics`` float64 (N, 4): fx, fy, cx, cy, px; ``camera_pose`` float64 (N, 7): the optical frame
  (x right, y down, z forward) in the world, position m then quaternion xyzw;
* ``object_scene`` int32 (M,): the scene of each object; ``object_class`` int16 (M,): its index into
  ``meta["classes"]``; ``object_id`` int32 (M,): its number in the scene (``apple_3``: 3);
* ``object_centre_m`` float32 (M, 3): its true centre, world frame, m;
* ``object_pixels`` int32 (M,): its pixels in the segmentation (0: hidden or out of view);
  ``object_box_px`` float32 (M, 4): u0, v0, u1, v1 around them, pixel u spanning [u, u + 1) (NaN when
  none); ``object_centre_px`` float32 (M, 2): their mean (pixel centres at u + 0.5), NaN when none;
* ``meta``: a JSON string: format, split, seed, first index, count, classes, randomisation, camera,
  layout, robot, command, seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from common.layout import PICKING_V1, Layout
from proto import CameraInfo, Header, Pose
from services.perception.learned import APPLE, BOX, SHOE_SOLE, ObjectClass
from twin.camera_config import CameraConfig

FORMAT = "hrcell-perception-scenes/1"
SCENE_UID, ROBOT = "picking-v1", "baxter"
SCENES_PER_BUILD = 50
"""Scenes rendered from one build of the cell (its worker and box sizes) before it is rebuilt."""
MAX_APPLES = 12
MAX_BOXES = 6
"""Clutter boxes."""
MAX_SOLES = 2
MAX_TASK_BOXES = 2
"""Task boxes of each of ``box_sizes_m`` the cell holds (a scene shows at most ``task_boxes[1]`` in all)."""
_HIDDEN_Z_M = -5.0
"""Where unused objects wait: under the floor, which hides them from the camera."""


@dataclass(frozen=True)
class Randomisation:
    """The ranges a split's scenes are drawn from, uniformly unless a field says otherwise."""

    apples: tuple[int, int] = (1, 10)
    """How many apples (both ends included; at most ``MAX_APPLES``)."""
    apple_spacing_m: float = 0.08
    """Least distance between two apples' centres (about 7 px at 2.4 m: two heatmap cells)."""
    in_buffer_probability: float = 0.15
    """Chance that an apple lies in a free place of a robot buffer rather than on the bench."""
    in_tray_probability: float = 0.1
    """Chance that an apple lies in the worker's tray (apples there are ``apple_spacing_m`` apart too)."""
    apple_colours: tuple[tuple[float, float, float], ...] = ((0.78, 0.1, 0.08), (0.55, 0.75, 0.15), (0.85, 0.35, 0.1))
    """Base colours (RGB, 0-1), the twin's red, green and orange apples."""
    apple_colour_jitter: float = 0.08
    """Each channel of an apple's colour moves by up to this from its base colour."""
    ambient: tuple[float, float] = (0.3, 0.55)
    """Ambient light, each channel before the tint (the twin: 0.45)."""
    directional: tuple[float, float] = (0.35, 0.85)
    """Directional light's intensity (the twin: 0.6)."""
    directional_elevation_deg: tuple[float, float] = (35.0, 85.0)
    """Angle of the directional light's rays below the horizon; their heading is drawn over the circle."""
    point: tuple[float, float] = (0.4, 1.0)
    """Point light's intensity (the twin: 0.8), placed 1.8-2.8 m up over the cell."""
    light_tint: float = 0.1
    """Each channel of each light moves by up to this fraction of its intensity (coloured light)."""
    soles: tuple[int, int] = (0, 2)
    """Shoe soles lying in the task areas (both ends included; at most ``MAX_SOLES``)."""
    sole_colours: tuple[tuple[float, float, float], ...] = ((0.15, 0.12, 0.1), (0.3, 0.3, 0.32), (0.55, 0.4, 0.26))
    """Base colours of the soles: the shoe station's dark rubber, grey and tan."""
    sole_colour_jitter: float = 0.04
    task_boxes: tuple[int, int] = (0, 2)
    """The task's parts boxes on the bench (both ends included; at most ``MAX_TASK_BOXES`` of each size)."""
    box_sizes_m: tuple[tuple[float, float, float], ...] = ((0.20, 0.15, 0.10), (0.18, 0.12, 0.07), (0.15, 0.15, 0.12),
                                                           (0.12, 0.12, 0.08))  # fmt: skip
    """The task boxes' sizes (length, width, height; ``learned.BOX`` is the largest of each)."""
    box_colours: tuple[tuple[float, float, float], ...] = ((0.62, 0.46, 0.3), (0.45, 0.33, 0.22), (0.8, 0.78, 0.72))
    """Base colours of the task boxes: cardboard, dark cardboard, plain white."""
    box_colour_jitter: float = 0.05
    boxes: tuple[int, int] = (0, 4)
    """Clutter boxes on the bench (both ends included; at most ``MAX_BOXES``)."""
    box_half_size_m: tuple[float, float] = (0.012, 0.04)
    """Half side of a clutter box along each of its axes (drawn per build of the cell): smaller than any task box."""
    clutter_colour_gap: float = 0.2
    """A clutter box's colour differs from every base colour of the task boxes by at least this in one channel."""
    worker_probability: float = 0.5
    """Chance that the worker stands at the bench, each hand reaching over it or resting."""
    robot_spread: float = 0.3
    """The robot's joints lie this fraction (drawn from 0 to it) of the way from home to a random
    configuration within their limits."""
    camera_shift_m: float = 0.03
    """The camera's position moves by up to this along each world axis."""
    camera_tilt_deg: float = 2.0
    """The camera turns by up to this about a random axis through it."""
    depth_noise_mm: tuple[float, float] = (0.0, 2.0)
    """Standard deviation of the Gaussian noise added to each depth reading (drawn per scene), mm."""

    def __post_init__(self) -> None:
        for name in ("apples", "ambient", "directional", "directional_elevation_deg", "point", "boxes",
                     "box_half_size_m", "depth_noise_mm", "soles", "task_boxes"):  # fmt: skip
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"{name} must be a range (low, high) with 0 <= low <= high, got {(lo, hi)}")
        if self.apples[1] > MAX_APPLES or self.boxes[1] > MAX_BOXES:
            raise ValueError(f"at most {MAX_APPLES} apples and {MAX_BOXES} boxes, got {self.apples} and {self.boxes}")
        if self.soles[1] > MAX_SOLES or self.task_boxes[1] > MAX_TASK_BOXES:
            raise ValueError(f"at most {MAX_SOLES} soles and {MAX_TASK_BOXES} task boxes, got {self.soles} and {self.task_boxes}")
        smallest = min(min(size[:2]) for size in self.box_sizes_m) if self.box_sizes_m else 0.0
        if not smallest > 2 * self.box_half_size_m[1]:
            raise ValueError(f"every task box must be wider than the largest clutter box ({2 * self.box_half_size_m[1]} m), "
                             f"got box_sizes_m {self.box_sizes_m}")
        for name in ("in_buffer_probability", "in_tray_probability", "worker_probability", "robot_spread"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if not (self.apple_colours and self.sole_colours and self.box_colours):
            raise ValueError("apple_colours, sole_colours and box_colours must each name at least one colour")


TRAINING = Randomisation()
HELD_OUT = replace(
    TRAINING,
    apple_colour_jitter=0.14,
    sole_colour_jitter=0.08,
    box_colour_jitter=0.1,
    ambient=(0.2, 0.7),
    directional=(0.15, 1.1),
    directional_elevation_deg=(20.0, 89.0),
    point=(0.2, 1.3),
    light_tint=0.2,
    boxes=(2, 6),
    worker_probability=0.7,
    robot_spread=0.45,
    camera_shift_m=0.05,
    camera_tilt_deg=3.5,
    depth_noise_mm=(0.0, 3.0),
)
"""Held-out scenes: lighting, clutter, camera jitter and depth noise partly outside ``TRAINING``."""


@dataclass(frozen=True)
class Split:
    name: str
    seed: int
    """The split's own seed: the first entry of every scene's seed sequence."""
    randomisation: Randomisation
    worker_population_seed: int
    """The workers of the split are drawn from ``Participant.sample`` with seeds from this one."""


SPLITS = {
    "train": Split("train", 101, TRAINING, 1),
    "val": Split("val", 202, TRAINING, 1),
    "heldout": Split("heldout", 303, HELD_OUT, 2),
}
"""``train`` for fitting, ``val`` (the same ranges, other seeds) to choose the epoch, ``heldout`` to report."""


def render_error_message() -> str | None:
    """Why this machine cannot render the scenes (with what would fix it), or None when it can."""
    from twin.render import render_error

    return render_error()


# --------------------------------------------------------------------------------------------------
# One scene


@dataclass
class LabelledObject:
    """One placed object of a scene and what the camera saw of it."""

    class_index: int
    object_id: int
    centre_m: np.ndarray
    """(3,) its true centre, world, m."""
    pixels: int
    """Its pixels in the segmentation."""
    box_px: np.ndarray
    """(4,) u0, v0, u1, v1 of those pixels (NaN when none)."""
    centre_px: np.ndarray
    """(2,) their mean, pixel centres at u + 0.5 (NaN when none)."""


@dataclass
class RenderedScene:
    rgb: np.ndarray
    """(H, W, 3) uint8."""
    depth_mm: np.ndarray
    """(H, W) uint16, 0: no reading."""
    info: CameraInfo
    objects: list[LabelledObject]


def label_objects(ids: np.ndarray, objects: Iterable[tuple[int, int, int, np.ndarray]]) -> list[LabelledObject]:
    """Labels from an (H, W) segmentation of instance ids: for each (segmentation id, class index,
    object id, true centre), its pixels, box and the mean of its pixels."""
    out = []
    for seg_id, class_index, object_id, centre in objects:
        v, u = np.nonzero(ids == seg_id)
        if len(u):
            box = np.array([u.min(), v.min(), u.max() + 1, v.max() + 1], dtype=np.float32)
            mean = np.array([u.mean() + 0.5, v.mean() + 0.5], dtype=np.float32)
        else:
            box, mean = np.full(4, np.nan, np.float32), np.full(2, np.nan, np.float32)
        out.append(LabelledObject(class_index, object_id, np.asarray(centre, float), int(len(u)), box, mean))
    return out


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def _count(rng: np.random.Generator, bounds: tuple[int, int]) -> int:
    return int(rng.integers(bounds[0], bounds[1] + 1))


def apple_places(layout: Layout, rng: np.random.Generator, n: int, r: Randomisation, radius_m: float) -> list[np.ndarray]:
    """Up to ``n`` apple centres (m, world), ``r.apple_spacing_m`` apart: on the bench areas (away from
    the worker's tray and the reset button), in the robots' buffer places or in the worker's tray."""
    from twin.scenes.picking import WORKER_TRAY_HALF_M

    h = layout.table_height_m
    tray, button = np.asarray(layout.worker_buffer[:2]), np.asarray(layout.reset_button[:2])
    buffers = [np.asarray(p[:2]) for places in layout.robot_buffers.values() for p in places]
    chosen: list[np.ndarray] = []
    for _ in range(50 * n):
        if len(chosen) == n:
            break
        kind = rng.random()
        if kind < r.in_buffer_probability:
            xy = buffers[int(rng.integers(len(buffers)))]
        elif kind < r.in_buffer_probability + r.in_tray_probability:
            xy = tray + rng.uniform(-1, 1, 2) * (WORKER_TRAY_HALF_M - radius_m - 0.004)
        else:
            a = layout.areas[int(rng.integers(len(layout.areas)))]
            xy = np.array([rng.uniform(a.x_m[0] + radius_m, a.x_m[1] - radius_m),
                           rng.uniform(a.y_m[0] + radius_m, a.y_m[1] - radius_m)])  # fmt: skip
            if np.abs(xy - tray).max() < WORKER_TRAY_HALF_M + 0.03 or np.abs(xy - button).max() < 0.06:
                continue
        if all(np.hypot(*(xy - c[:2])) >= r.apple_spacing_m for c in chosen):
            chosen.append(np.array([xy[0], xy[1], h + radius_m]))
    return chosen


@dataclass(frozen=True)
class Rect:
    """An object's footprint on the bench: a rectangle (x, y) m, turned by ``yaw_rad``."""

    centre_xy_m: tuple[float, float]
    half_m: tuple[float, float]
    yaw_rad: float = 0.0

    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        return np.array([c, s]), np.array([-s, c])

    def corners(self) -> np.ndarray:
        ax, ay = self.axes()
        return np.array([self.centre_xy_m + sx * self.half_m[0] * ax + sy * self.half_m[1] * ay
                         for sx in (-1, 1) for sy in (-1, 1)])  # fmt: skip

    def overlaps(self, other: Rect, gap_m: float) -> bool:
        """Whether the two rectangles come closer than ``gap_m``: no axis of theirs separates them by that much."""
        d = np.subtract(other.centre_xy_m, self.centre_xy_m)
        mine, theirs = self.axes(), other.axes()
        for n in (*mine, *theirs):
            reach = sum(h * abs(a @ n) for h, a in zip(self.half_m, mine, strict=True)) + \
                sum(h * abs(a @ n) for h, a in zip(other.half_m, theirs, strict=True))  # fmt: skip
            if abs(d @ n) > reach + gap_m:
                return False
        return True


@dataclass
class Body:
    """One object of a class that the cell holds, shown or hidden (under the floor) in each scene."""

    entity: Any
    materials: list[Any]
    """Its render materials (their colour is drawn per scene)."""
    size_m: tuple[float, float, float]
    """Its length (along its own x), width and height, m."""
    centre_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Its true centre in its own frame (a sole's mesh is not centred on its area's centroid), m."""


@dataclass(frozen=True)
class Placed:
    """Where one ``Body`` goes in a scene: its entity's position (m, world) and yaw about z (rad)."""

    body: int
    position_m: np.ndarray
    yaw_rad: float = 0.0


OBJECT_GAP_M = 0.03
"""Least gap between the footprints of two objects (soles, task boxes, clutter) or an object and an apple."""
FIXTURE_GAP_M = 0.02
"""Least gap between a sole's or a task box's footprint and the tray, the reset button or a buffer place."""


def fixture_footprints(layout: Layout) -> list[Rect]:
    """Where soles and task boxes do not go: the worker's tray, the reset button and the robots' buffer places."""
    from twin.scenes.picking import WORKER_TRAY_HALF_M

    tray, button = layout.worker_buffer, layout.reset_button
    out = [Rect((tray[0], tray[1]), (WORKER_TRAY_HALF_M + 0.008,) * 2), Rect((button[0], button[1]), (0.03, 0.03))]
    return out + [Rect((p[0], p[1]), (0.044, 0.044)) for places in layout.robot_buffers.values() for p in places]


def free_spot(layout: Layout, rng: np.random.Generator, half_m: tuple[float, float], taken: list[Rect],
              keep_out: list[Rect], *, in_areas: bool, full_turn: bool, tries: int = 30) -> Rect | None:
    """A footprint of half sides ``half_m`` wholly on the bench (1 cm from its edges), its centre in a
    task area (``in_areas``) or anywhere on the bench, at a yaw drawn over the circle (``full_turn``)
    or half of it, clear of ``taken`` by ``OBJECT_GAP_M`` and of ``keep_out`` by ``FIXTURE_GAP_M``;
    None when ``tries`` draws find none."""
    (bx, by), (sx, sy) = layout.bench_centre_xy_m, layout.bench_size_m[:2]
    for _ in range(tries):
        if in_areas:
            a = layout.areas[int(rng.integers(len(layout.areas)))]
            xy = (rng.uniform(*a.x_m), rng.uniform(*a.y_m))
        else:
            xy = (rng.uniform(bx - sx / 2, bx + sx / 2), rng.uniform(by - sy / 2, by + sy / 2))
        rect = Rect((float(xy[0]), float(xy[1])), half_m, float(rng.uniform(0, 2 * np.pi if full_turn else np.pi)))
        corners = rect.corners()
        if (np.abs(corners[:, 0] - bx) > sx / 2 - 0.01).any() or (np.abs(corners[:, 1] - by) > sy / 2 - 0.01).any():
            continue
        if any(rect.overlaps(t, OBJECT_GAP_M) for t in taken) or any(rect.overlaps(k, FIXTURE_GAP_M) for k in keep_out):
            continue
        return rect
    return None


def place_apples(layout: Layout, rng: np.random.Generator, r: Randomisation, bodies: list[Body], taken: list[Rect]
                 ) -> list[Placed]:
    """``apple_places`` for a count drawn from ``r.apples``; their footprints join ``taken``."""
    radius = bodies[0].size_m[0] / 2
    centres = apple_places(layout, rng, _count(rng, r.apples), r, radius)[:len(bodies)]
    taken += [Rect((float(c[0]), float(c[1])), (radius, radius)) for c in centres]
    return [Placed(i, c) for i, c in enumerate(centres)]


def place_soles(layout: Layout, rng: np.random.Generator, r: Randomisation, bodies: list[Body], taken: list[Rect]
                ) -> list[Placed]:
    """A count drawn from ``r.soles`` of soles lying flat, their centres in the task areas (the
    collaborative strip among them), at any yaw, clear of the other objects and the fixtures."""
    out = []
    for i in range(min(_count(rng, r.soles), len(bodies))):
        length, width, thickness = bodies[i].size_m
        rect = free_spot(layout, rng, (length / 2, width / 2), taken, fixture_footprints(layout), in_areas=True, full_turn=True)
        if rect is None:
            continue
        taken.append(rect)
        out.append(Placed(i, _entity_position(rect, bodies[i], layout.table_height_m + thickness / 2), rect.yaw_rad))
    return out


def place_task_boxes(layout: Layout, rng: np.random.Generator, r: Randomisation, bodies: list[Body], taken: list[Rect]
                     ) -> list[Placed]:
    """A count drawn from ``r.task_boxes`` of boxes, each of a size drawn from ``r.box_sizes_m``,
    standing anywhere on the bench at any yaw, clear of the other objects and the fixtures."""
    free = list(range(len(bodies)))
    out = []
    for _ in range(_count(rng, r.task_boxes)):
        size = r.box_sizes_m[int(rng.integers(len(r.box_sizes_m)))]
        of_size = [i for i in free if np.allclose(bodies[i].size_m, size)]
        if not of_size:
            continue
        i = of_size[0]
        rect = free_spot(layout, rng, (size[0] / 2, size[1] / 2), taken, fixture_footprints(layout), in_areas=False,
                         full_turn=False)  # fmt: skip
        if rect is None:
            continue
        free.remove(i)
        taken.append(rect)
        out.append(Placed(i, _entity_position(rect, bodies[i], layout.table_height_m + size[2] / 2), rect.yaw_rad))
    return out


def clutter_colour(rng: np.random.Generator, r: Randomisation) -> np.ndarray:
    """A clutter box's colour (RGB, 0-1): at least ``r.clutter_colour_gap`` from every task box's base
    colour in some channel (the last of 20 draws if none is)."""
    boxes = np.asarray(r.box_colours)
    for _ in range(20):
        colour = rng.uniform(0.05, 0.95, 3)
        if (np.abs(boxes - colour).max(axis=1) >= r.clutter_colour_gap).all():
            break
    return colour


def _entity_position(rect: Rect, body: Body, centre_z_m: float) -> np.ndarray:
    """Where a body's entity goes for its true centre to lie over ``rect``'s centre at ``centre_z_m``."""
    ax, ay = rect.axes()
    off = body.centre_offset_m[0] * ax + body.centre_offset_m[1] * ay
    return np.array([rect.centre_xy_m[0] - off[0], rect.centre_xy_m[1] - off[1], centre_z_m - body.centre_offset_m[2]])


def _yaw_quaternion(yaw_rad: float) -> list[float]:
    """(w, x, y, z), SAPIEN's order."""
    return [float(np.cos(yaw_rad / 2)), 0.0, 0.0, float(np.sin(yaw_rad / 2))]


Placer = Callable[[Layout, np.random.Generator, Randomisation, list[Body], list[Rect]], list[Placed]]


@dataclass(frozen=True)
class ClassScene:
    """How scenes hold a class: its objects' placer and where their colours come from."""

    cls: ObjectClass
    place: Placer
    colours: str
    """The ``Randomisation`` field of the base colours."""
    jitter: str
    """The ``Randomisation`` field of how far each channel moves from its base colour."""


PLACERS: dict[str, ClassScene] = {
    "apple": ClassScene(APPLE, place_apples, "apple_colours", "apple_colour_jitter"),
    "shoe_sole": ClassScene(SHOE_SOLE, place_soles, "sole_colours", "sole_colour_jitter"),
    "box": ClassScene(BOX, place_task_boxes, "box_colours", "box_colour_jitter"),
}
"""Per class name, how its objects go in a scene (what ``--classes`` may name), in the order they are placed."""
DEFAULT_CLASSES = tuple(PLACERS)


def sole_outline_centroid() -> tuple[float, float]:
    """The centroid of the area of the shoe station's sole outline in its own frame, m (its mesh is
    centred on its length, and the toe is wider than the heel)."""
    from twin.scenes.shoe import sole_outline

    x, y = sole_outline(64).T
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    area = cross.sum() / 2
    return float(((x + np.roll(x, -1)) * cross).sum() / (6 * area)), float(((y + np.roll(y, -1)) * cross).sum() / (6 * area))


class SceneRenderer:
    """One SAPIEN cell whose objects, clutter, lights and camera are drawn again for each scene of a
    split; ``render(i)`` gives scene ``i``. Needs a render device (``render_error_message``)."""

    def __init__(self, split: Split, camera: CameraConfig, *, seed: int = 0, classes: tuple[str, ...] = DEFAULT_CLASSES):
        reason = render_error_message()
        if reason is not None:
            raise RuntimeError(f"the perception scenes are rendered by SAPIEN, and this machine cannot render: {reason}")
        unknown = [c for c in classes if c not in PLACERS]
        if unknown or not classes:
            raise ValueError(f"classes {unknown or list(classes)}: the classes scenes can hold are {', '.join(PLACERS)}")
        self.split, self.camera_config, self.seed = split, camera, seed
        self.classes = [PLACERS[c].cls for c in classes]
        self.layout = PICKING_V1
        self._build_index: int | None = None

    # --- building -------------------------------------------------------------------------------------
    def _build(self, build_index: int) -> None:
        import sapien

        from twin.camera import CameraTwin
        from twin.scenes import build_scene
        from twin.scenes.build import add_box
        from twin.worker import BodyModel, Participant
        from twin.worker_body import WorkerBody

        rng = np.random.default_rng([self.split.seed, self.seed, build_index, 1 << 20])
        r = self.split.randomisation
        self.cell = build_scene(SCENE_UID, robot=ROBOT, render=True, seed=int(rng.integers(1 << 31)), n_apples=0)
        scene = self.cell.scene
        self.camera = CameraTwin(scene, self.camera_config)
        self.lights = {type(c).__name__: c for e in scene.entities for c in e.components
                       if type(c).__name__ in ("RenderDirectionalLightComponent", "RenderPointLightComponent")}  # fmt: skip
        self.objects = [self._bodies(cls) for cls in self.classes]
        self.boxes = []
        for i in range(MAX_BOXES):
            half = tuple(_uniform(rng, r.box_half_size_m) for _ in range(3))
            e = add_box(scene, f"clutter_box_{i}", half, sapien.Pose([0.0, 0.0, _HIDDEN_Z_M]), color=(1, 1, 1, 1),
                        render=True, collide=False)  # fmt: skip
            material = e.find_component_by_type(sapien.render.RenderBodyComponent).render_shapes[0].material
            self.boxes.append((e, np.asarray(half), material))
        participant_seed = int(np.random.default_rng([self.split.worker_population_seed, build_index]).integers(1 << 31))
        self.body_model = BodyModel(Participant.sample(participant_seed))
        self.worker = WorkerBody(scene, self._worker_pose(rng, reach=False).capsules, render=True)
        self.robot_home = self.cell.articulation.get_qpos().copy()
        limits = self.cell.articulation.get_qlimits()
        self.robot_limits = np.clip(limits, -np.pi, np.pi)
        self._build_index = build_index

    def _bodies(self, cls: ObjectClass) -> list[Body]:
        """The objects of ``cls`` the cell holds: ``MAX_APPLES`` spheres, ``MAX_SOLES`` sole meshes, or
        ``MAX_TASK_BOXES`` boxes of each of the split's box sizes."""
        import sapien

        from twin.scenes.build import add_box, add_sphere
        from twin.scenes.shoe import sole_mesh_files

        scene, hidden = self.cell.scene, (0.0, 0.0, _HIDDEN_Z_M)

        def materials(entity: Any) -> list[Any]:
            shapes = entity.find_component_by_type(sapien.render.RenderBodyComponent).render_shapes
            return [part.material for shape in shapes for part in getattr(shape, "parts", None) or [shape]]

        out = []
        if cls.shape == "sphere":
            for i in range(1, MAX_APPLES + 1):
                e = add_sphere(scene, f"{cls.name}_{i}", cls.radius_m, hidden, color=(1, 1, 1, 1), render=True, mass_kg=0.15)
                out.append(Body(e, materials(e), cls.size_m))
        elif cls.shape == "flat":
            whole, _ = sole_mesh_files()
            cx, cy = sole_outline_centroid()
            for i in range(1, MAX_SOLES + 1):
                b = scene.create_actor_builder()
                b.add_visual_from_file(str(whole), material=sapien.render.RenderMaterial(base_color=[1, 1, 1, 1]))
                e = b.build_static(name=f"{cls.name}_{i}")
                e.set_pose(sapien.Pose(hidden))
                out.append(Body(e, materials(e), cls.size_m, (cx, cy, 0.0)))
        else:
            sizes = self.split.randomisation.box_sizes_m
            for k, size in enumerate(sizes):
                for j in range(MAX_TASK_BOXES):
                    half = tuple(v / 2 for v in size)
                    e = add_box(scene, f"{cls.name}_{k * MAX_TASK_BOXES + j + 1}", half, sapien.Pose(hidden),
                                color=(1, 1, 1, 1), render=True, collide=False)  # fmt: skip
                    out.append(Body(e, materials(e), tuple(size)))
        return out

    # --- drawing a scene ------------------------------------------------------------------------------
    def _worker_pose(self, rng: np.random.Generator, *, reach: bool):
        """A posture of the worker at its place: each hand over a random point of the bench (when
        ``reach``, for each hand with even odds) or resting near the body."""
        from twin.worker import HandShape
        from twin.worker.body import SIDES, grasp_offset, hand_rotation

        lay, body = self.layout, self.body_model
        stand = np.array([*lay.worker_stand_xy_m, 0.0]) + np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.05, 0.05), 0.0])
        facing = np.array([rng.uniform(-0.2, 0.2), 1.0, 0.0])
        forward, right = body.frame(facing)
        wrists, rotations, shapes = {}, {}, {}
        for side in SIDES:
            sgn = 1.0 if side == "right" else -1.0
            shoulder = body.upright_shoulder(stand, facing, side)
            goal = np.array([rng.uniform(-0.55, 0.55), rng.uniform(-0.35, 0.15), lay.table_height_m + rng.uniform(0.03, 0.25)])
            if not (reach and rng.random() < 0.5 and body.can_reach(stand, facing, side, goal)):
                goal = stand + forward * 0.25 + right * sgn * 0.18
                goal[2] = lay.table_height_m + 0.12
            rot = hand_rotation(goal - (shoulder - forward * 0.3), rng.uniform(0.2, 0.7))
            wrists[side] = goal - rot @ grasp_offset(body.p.hand_m, APPLE.radius_m)
            rotations[side], shapes[side] = rot, HandShape(grip=float(rng.uniform(0, 1)))
        return body.pose(stand, facing, wrists, rotations, shapes)

    def _light(self, rng: np.random.Generator) -> None:
        import sapien

        r = self.split.randomisation

        def colour(intensity: float) -> list[float]:
            return list(intensity * (1.0 + rng.uniform(-r.light_tint, r.light_tint, 3)))

        self.cell.scene.set_ambient_light(colour(_uniform(rng, r.ambient)))
        sun = self.lights["RenderDirectionalLightComponent"]
        sun.set_color(colour(_uniform(rng, r.directional)))
        elevation, heading = np.deg2rad(_uniform(rng, r.directional_elevation_deg)), rng.uniform(0, 2 * np.pi)
        ray = [np.cos(elevation) * np.cos(heading), np.cos(elevation) * np.sin(heading), -np.sin(elevation)]
        sun.set_entity_pose(sapien.Pose([0, 0, 0], sapien.math.shortest_rotation([1, 0, 0], ray)))
        bulb = self.lights["RenderPointLightComponent"]
        bulb.set_color(colour(_uniform(rng, r.point)))
        bulb.set_entity_pose(sapien.Pose([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(1.8, 2.8)]))

    def _camera(self, rng: np.random.Generator) -> None:
        import sapien
        from scipy.spatial.transform import Rotation

        from twin.camera import look_at

        r, c = self.split.randomisation, self.camera_config
        eye = np.asarray(c.eye_m, float) + rng.uniform(-r.camera_shift_m, r.camera_shift_m, 3)
        axis = rng.normal(size=3)
        tilt = Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.deg2rad(rng.uniform(0, r.camera_tilt_deg)))
        x, y, z, w = tilt.as_quat()
        self.camera.camera.entity.set_pose(look_at(eye, np.asarray(c.target_m, float)) * sapien.Pose([0, 0, 0], [w, x, y, z]))

    def render(self, index: int) -> RenderedScene:
        """Scene ``index`` of the split (the same scene whenever it is asked for)."""
        import sapien

        if index < 0:
            raise ValueError(f"scene index must be >= 0, got {index}")
        if self._build_index != index // SCENES_PER_BUILD:
            self._build(index // SCENES_PER_BUILD)
        rng = np.random.default_rng([self.split.seed, self.seed, index])
        r, lay = self.split.randomisation, self.layout
        self._light(rng)
        self._camera(rng)
        placed: list[tuple[int, int, int, np.ndarray]] = []
        taken: list[Rect] = []
        for k, cls in enumerate(self.classes):
            spec, bodies = PLACERS[cls.name], self.objects[k]
            where = {p.body: p for p in spec.place(lay, rng, r, bodies, taken)}
            colours, jitter = getattr(r, spec.colours), getattr(r, spec.jitter)
            for i, body in enumerate(bodies):
                p = where.get(i)
                if p is None:
                    body.entity.set_pose(sapien.Pose([0.0, 0.0, _HIDDEN_Z_M]))
                    continue
                body.entity.set_pose(sapien.Pose(p.position_m, _yaw_quaternion(p.yaw_rad)))
                base = np.asarray(colours[int(rng.integers(len(colours)))])
                colour = [*np.clip(base + rng.uniform(-1, 1, 3) * jitter, 0, 1), 1.0]
                for material in body.materials:
                    material.set_base_color(colour)
                c, s_ = np.cos(p.yaw_rad), np.sin(p.yaw_rad)
                ox, oy, oz = body.centre_offset_m
                centre = p.position_m + np.array([c * ox - s_ * oy, s_ * ox + c * oy, oz])
                placed.append((body.entity.per_scene_id, k, i + 1, centre))
        n_boxes = _count(rng, r.boxes)
        (bx, by), (sx, sy) = lay.bench_centre_xy_m, lay.bench_size_m[:2]
        for i, (entity, half, material) in enumerate(self.boxes):
            pose = sapien.Pose([0.0, 0.0, _HIDDEN_Z_M])
            if i < n_boxes:
                for _ in range(30):
                    rect = Rect((rng.uniform(bx - sx / 2 + 0.05, bx + sx / 2 - 0.05), rng.uniform(by - sy / 2 + 0.05, by + sy / 2 - 0.05)),
                                (float(half[0]), float(half[1])), float(rng.uniform(0, np.pi)))  # fmt: skip
                    if not any(rect.overlaps(t, OBJECT_GAP_M) for t in taken):
                        pose = sapien.Pose([*rect.centre_xy_m, lay.table_height_m + half[2]], _yaw_quaternion(rect.yaw_rad))
                        taken.append(rect)
                        break
            entity.set_pose(pose)
            material.set_base_color([*clutter_colour(rng, r), 1.0])
        if rng.random() < r.worker_probability:
            self.worker.place(self._worker_pose(rng, reach=True).capsules)
        else:
            for entity in self.worker.entities.values():
                entity.set_pose(sapien.Pose([0.0, 0.0, _HIDDEN_Z_M]))
        lo, hi = self.robot_limits[:, 0], self.robot_limits[:, 1]
        spread = rng.uniform(0, r.robot_spread)
        self.cell.articulation.set_qpos(self.robot_home + spread * (rng.uniform(lo, hi) - self.robot_home))
        self.cell.scene.update_render()
        frame = self.camera.capture()
        depth = frame.depth_mm
        sigma = _uniform(rng, r.depth_noise_mm)
        if sigma > 0:
            noisy = np.rint(depth + rng.normal(0.0, sigma, depth.shape))
            depth = np.where(depth > 0, np.clip(noisy, 1, 65535), 0).astype(np.uint16)
        info = self.camera.info(Header())
        return RenderedScene(frame.rgb, depth, info, label_objects(frame.ids, placed))

    def render_set(self, indices: range, *, progress: Callable[[int, int], None] | None = None,
                   meta: dict[str, Any] | None = None) -> SceneSet:
        """The scenes ``indices`` (consecutive) as a ``SceneSet``, ``meta`` added to its own."""
        t0 = time.perf_counter()
        scenes, objects = [], []
        for n, i in enumerate(indices):
            s = self.render(i)
            scenes.append(s)
            objects += [(n, o) for o in s.objects]
            if progress is not None:
                progress(n + 1, len(indices))
        pose = [(*s.info.camera_to_parent.position_m, *s.info.camera_to_parent.orientation_xyzw) for s in scenes]
        split = self.split
        meta = {**(meta or {}), "format": FORMAT, "split": split.name, "seed": self.seed, "start": indices.start,
                "count": len(indices), "classes": [asdict(c) for c in self.classes],
                "randomisation": asdict(split.randomisation), "split_seed": split.seed, "camera": asdict(self.camera_config),
                "layout": self.layout.name, "scene": SCENE_UID, "robot": ROBOT, "seconds": time.perf_counter() - t0}  # fmt: skip
        return SceneSet(
            rgb=np.stack([s.rgb for s in scenes]), depth_mm=np.stack([s.depth_mm for s in scenes]),
            intrinsics=np.array([(s.info.fx_px, s.info.fy_px, s.info.cx_px, s.info.cy_px) for s in scenes]),
            camera_pose=np.array(pose, dtype=np.float64),
            object_scene=np.array([n for n, _ in objects], np.int32).reshape(-1),
            object_class=np.array([o.class_index for _, o in objects], np.int16).reshape(-1),
            object_id=np.array([o.object_id for _, o in objects], np.int32).reshape(-1),
            object_centre_m=np.array([o.centre_m for _, o in objects], np.float32).reshape(-1, 3),
            object_pixels=np.array([o.pixels for _, o in objects], np.int32).reshape(-1),
            object_box_px=np.array([o.box_px for _, o in objects], np.float32).reshape(-1, 4),
            object_centre_px=np.array([o.centre_px for _, o in objects], np.float32).reshape(-1, 2),
            meta=meta,
        )  # fmt: skip


# --------------------------------------------------------------------------------------------------
# A set of scenes


@dataclass
class SceneSet:
    """Scenes in the file format's arrays (see the module's doc)."""

    rgb: np.ndarray
    depth_mm: np.ndarray
    intrinsics: np.ndarray
    camera_pose: np.ndarray
    object_scene: np.ndarray
    object_class: np.ndarray
    object_id: np.ndarray
    object_centre_m: np.ndarray
    object_pixels: np.ndarray
    object_box_px: np.ndarray
    object_centre_px: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.rgb)

    @property
    def classes(self) -> list[ObjectClass]:
        return [ObjectClass.from_dict(c) for c in self.meta["classes"]]

    def info(self, i: int) -> CameraInfo:
        """The ``CameraInfo`` of scene ``i``."""
        fx, fy, cx, cy = (float(v) for v in self.intrinsics[i])
        pose = self.camera_pose[i]
        h, w = self.depth_mm.shape[1:]
        return CameraInfo(header=Header(), camera_id=self.meta.get("camera", {}).get("camera_id", "kinect"),
                          width_px=w, height_px=h, fx_px=fx, fy_px=fy, cx_px=cx, cy_px=cy,
                          distortion=[0.0] * 5, parent_frame="world",
                          camera_to_parent=Pose(position_m=tuple(float(v) for v in pose[:3]),
                                                orientation_xyzw=tuple(float(v) for v in pose[3:])))  # fmt: skip

    def objects_of(self, i: int) -> np.ndarray:
        """Indices (into the ``object_*`` arrays) of scene ``i``'s objects."""
        return np.nonzero(self.object_scene == i)[0]

    def subset(self, indices: Iterable[int]) -> SceneSet:
        """The scenes ``indices`` (renumbered from 0) with their objects."""
        idx = np.asarray(list(indices), dtype=np.int64)
        renumber = np.full(len(self), -1, np.int64)
        renumber[idx] = np.arange(len(idx))
        keep = np.isin(self.object_scene, idx)
        objects = {name: getattr(self, name)[keep] for name in _OBJECT_ARRAYS}
        objects["object_scene"] = renumber[self.object_scene[keep]].astype(np.int32)
        return SceneSet(rgb=self.rgb[idx], depth_mm=self.depth_mm[idx], intrinsics=self.intrinsics[idx],
                        camera_pose=self.camera_pose[idx], meta=dict(self.meta), **objects)  # fmt: skip


_OBJECT_ARRAYS = ("object_scene", "object_class", "object_id", "object_centre_m", "object_pixels", "object_box_px",
                  "object_centre_px")  # fmt: skip
_SCENE_ARRAYS = ("rgb", "depth_mm", "intrinsics", "camera_pose")


def render_scenes(split: str, count: int, camera: CameraConfig, *, seed: int = 0, start: int = 0,
                  classes: tuple[str, ...] = DEFAULT_CLASSES, progress: Callable[[int, int], None] | None = None,
                  meta: dict[str, Any] | None = None) -> SceneSet:
    """Scenes ``start`` .. ``start + count - 1`` of ``split`` (a key of ``SPLITS``)."""
    if split not in SPLITS:
        raise ValueError(f"split {split!r}: the splits are {', '.join(SPLITS)}")
    if count < 1 or start < 0:
        raise ValueError(f"count must be at least 1 and start at least 0, got {count} and {start}")
    renderer = SceneRenderer(SPLITS[split], camera, seed=seed, classes=classes)
    return renderer.render_set(range(start, start + count), progress=progress, meta=meta)


def save_scenes(scenes: SceneSet, path: str | Path) -> Path:
    """Write ``scenes`` as a compressed ``.npz`` (atomically: a temporary file, then renamed)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    arrays = {name: getattr(scenes, name) for name in (*_SCENE_ARRAYS, *_OBJECT_ARRAYS)}
    tmp = p.with_name(p.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez_compressed(f, meta=np.array(json.dumps(scenes.meta)), **arrays)
    tmp.replace(p)
    return p


def load_scenes(path: str | Path) -> SceneSet:
    """Read a file ``save_scenes`` wrote; refuses another format."""
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        if meta.get("format") != FORMAT:
            raise ValueError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
        return SceneSet(meta=meta, **{name: z[name] for name in (*_SCENE_ARRAYS, *_OBJECT_ARRAYS)})


# --------------------------------------------------------------------------------------------------
# hrcell perception dataset

DEFAULT_DEPLOY = "deploy/cell.sim.yaml"
DEFAULT_COUNTS = {"train": 2400, "val": 300, "heldout": 300}
QUICK_COUNT = 24


def camera_from(path: str) -> CameraConfig:
    """The cell's camera: the twin's in the deploy file ``path``."""
    from services.intent.dataset import deploy_camera  # the twin's camera of a deploy file, shared

    return deploy_camera(path)


def camera_for_rendering(path: str) -> tuple[CameraConfig | None, int]:
    """For a command that renders: (the camera of deploy file ``path``, 0), or (None, its exit status)
    with the reason printed when the file gives no camera (2) or this machine cannot render (1)."""
    try:
        camera = camera_from(path)
    except (OSError, ValueError) as exc:
        print(f"--camera-from {path}: {exc}", file=sys.stderr)
        return None, 2
    reason = render_error_message()
    if reason is not None:
        print(f"cannot render the scenes: {reason}", file=sys.stderr)
        return None, 1
    return camera, 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hrcell perception dataset``."""
    parser.add_argument("--split", choices=sorted(SPLITS), default="train",
                        help="train and val share their ranges; heldout's reach outside them (other seeds for each)")
    parser.add_argument("--scenes", type=int, default=None, metavar="N",
                        help=f"how many (default {DEFAULT_COUNTS}; {QUICK_COUNT} with --quick)")
    parser.add_argument("--start", type=int, default=0, metavar="I", help="the first scene's index in the split")
    parser.add_argument("--seed", type=int, default=0, help="seed of the scenes (with the split's own)")
    parser.add_argument("--classes", default=",".join(DEFAULT_CLASSES),
                        help="comma-separated object classes (default and known: %(default)s)")
    parser.add_argument("--out", default=None, metavar="PATH",
                        help="the .npz to write (default data/perception/{split}.npz, {split}-quick.npz with --quick)")
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_COUNT} scenes")
    parser.add_argument("--camera-from", default=DEFAULT_DEPLOY, metavar="DEPLOY_FILE",
                        help="the camera of this deploy file's twin (default: %(default)s)")


def run(args: argparse.Namespace) -> int:
    """``hrcell perception dataset``: render, save, print the counts."""
    from common.verbs import command_line

    n = args.scenes if args.scenes is not None else (QUICK_COUNT if args.quick else DEFAULT_COUNTS[args.split])
    if n < 1 or args.start < 0:
        print("--scenes must be at least 1 and --start at least 0", file=sys.stderr)
        return 2
    camera, status = camera_for_rendering(args.camera_from)
    if camera is None:
        return status
    out = Path(args.out or f"data/perception/{args.split}{'-quick' if args.quick else ''}.npz")
    classes = tuple(c.strip() for c in args.classes.split(",") if c.strip())
    print(f"rendering {n} {args.split} scenes from #{args.start}, camera at {list(camera.eye_m)} looking at "
          f"{list(camera.target_m)} ({args.camera_from})", file=sys.stderr, flush=True)  # fmt: skip

    def progress(i: int, total: int) -> None:
        if i % 50 == 0 or i == total:
            print(f"  {i}/{total} scenes", file=sys.stderr, flush=True)

    try:
        scenes = render_scenes(args.split, n, camera, seed=args.seed, start=args.start, classes=classes,
                               progress=progress, meta={"command": command_line()})  # fmt: skip
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 2
    save_scenes(scenes, out)
    seen = scenes.object_pixels > 0
    print(f"{out}: {len(scenes)} scenes in {scenes.meta['seconds']:.0f} s, {len(scenes.object_pixels)} objects "
          f"({int(seen.sum())} in view, {int((scenes.object_pixels >= 4).sum())} with 4 px or more)")  # fmt: skip
    return 0
