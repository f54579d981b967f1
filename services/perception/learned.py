"""The learned detector at run time: one registered RGB-D frame in, ``DetectedObject``s out, through a
small CenterNet-style network run by onnxruntime (no torch here; ``services.perception.net`` trains it).

Consumes a colour image (H, W, 3) uint8 RGB, its registered depth (H, W) uint16 mm (0: no reading), the
camera's ``CameraInfo`` (intrinsics; ``camera_to_parent``, the optical frame in the world: x right, y
down, z forward), the cell's ``Layout`` (the bench top's height) and a model folder; produces objects
with class, confidence (the heatmap's peak), 2D box (px) and 3D centroid (m, world frame).

Method:

1. the network's input (``network_input``), 5 x H x W float32: the colour, normalised, and the height
   of every pixel's surface above the bench top (depth back-projected into the world), clipped and
   scaled, with a channel that is 1 where the depth has a reading;
2. the network (``model.onnx``) gives, at 1/``STRIDE`` of the image's resolution, a heatmap per class
   (sigmoid; an object's centre peaks) and four box channels per cell: the centre's offset inside the
   cell (cells) and the box's width and height (cells);
3. decoding (``decode``): the cells that are the largest of their 3 x 3 neighbourhood and reach
   ``peak_threshold``, each with its box;
4. the centroid (``locate``), by the class's shape, from the depth pixels of the box whose height above
   the bench lies in the class's band (above ``min_height_m``, below its top plus
   ``max_height_margin_m``): for a sphere, a sphere of the class's radius fitted to them as the
   classical detector does (``classical.fit_sphere``), then fitted again to the band's pixels of the
   box widened by ``box_margin_px`` that lie within ``inlier_m`` of that sphere; for a flat object (a
   shoe sole) or a box, the band's pixels of the widened box connected to the peak's centre, placed by
   the rules of ``shapes`` (a sole: its top's mean, lowered by half its thickness; a box: its top
   face's mean, lowered by half its height above the bench), when the region shows most of the object
   (``flat_min_length``, ``cuboid_min_width``). A detection with fewer than ``min_points`` pixels, or
   a sole or box mostly hidden, cannot be placed in 3D and is dropped.

The model folder holds ``model.onnx`` and ``model.json`` (format ``MODEL_FORMAT``): the classes with
their shape and size, the input normalisation, the stride, and the command and seed that trained it.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np

from common.layout import Layout
from proto import CameraInfo, DetectedObject
from services.perception.classical import back_project, fit_sphere
from services.perception.shapes import cuboid_centre, flat_centre, footprint

MODEL_FORMAT = "hrcell-perception-model/1"
DEFAULT_MODEL_DIR = Path(__file__).resolve().parent / "model"
"""The shipped model (``hrcell perception train`` writes it)."""
ONNX_FILE, META_FILE = "model.onnx", "model.json"
ONNX_INPUT, ONNX_HEATMAP, ONNX_BOX = "image", "heatmap", "box"
STRIDE = 4
"""Image pixels per heatmap cell along each axis."""
INPUT_CHANNELS = 5
"""Red, green, blue, height above the bench, depth reading present."""
SHAPES = ("sphere", "flat", "cuboid")
"""The object shapes whose 3D centroid ``locate`` knows how to find (``shapes.centre_of`` states each rule)."""


@dataclass(frozen=True)
class ObjectClass:
    """A class the detector reports: its name (``DetectedObject.class_name``) and its shape and size,
    which the 3D centroid needs. Adding a class: a placer for it in ``scenes.PLACERS``, and a shape
    from ``SHAPES`` (or a centroid rule for a new one in ``shapes``).

    The shapes: ``sphere`` (an apple; ``size_m`` its diameter three times), ``flat`` (a slab of known
    thickness lying on the bench, a shoe sole; ``size_m`` its length, width and thickness) and
    ``cuboid`` (a box standing on the bench whose size varies from one to the next; ``size_m`` the
    largest length, width and height a box of the class has, which bound its height band)."""

    name: str
    shape: str
    """One of ``SHAPES``."""
    size_m: tuple[float, float, float]
    """Length, width and height, m (see the class's doc for what each shape means by them)."""

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise ValueError(f"class {self.name!r}: shape {self.shape!r} (shapes the centroid knows: {', '.join(SHAPES)})")
        object.__setattr__(self, "size_m", tuple(float(v) for v in self.size_m))
        if len(self.size_m) != 3 or not min(self.size_m) > 0:
            raise ValueError(f"class {self.name!r}: size_m must be three lengths above 0, got {self.size_m}")

    @property
    def radius_m(self) -> float:
        """Half the object's width: a sphere's radius, m."""
        return self.size_m[1] / 2

    @property
    def height_m(self) -> float:
        """How far the object's top stands above the surface it rests on (the tallest of its class), m."""
        return self.size_m[2]

    @classmethod
    def sphere(cls, name: str, radius_m: float) -> ObjectClass:
        return cls(name, "sphere", (2 * radius_m,) * 3)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ObjectClass:
        if "size_m" not in d:  # a model.json written before the size: a sphere by its radius
            return cls.sphere(str(d["name"]), float(d["radius_m"]))
        return cls(name=str(d["name"]), shape=str(d["shape"]), size_m=tuple(float(v) for v in d["size_m"]))


APPLE = ObjectClass.sphere("apple", 0.02)
"""The twin's apple (``twin.scenes.picking.APPLE_RADIUS_M``; not imported, that module needs SAPIEN).
Its centroid: a sphere of its radius fitted to the cap the camera sees (``classical.fit_sphere``)."""
SHOE_SOLE = ObjectClass("shoe_sole", "flat", (0.285, 0.105, 0.012))
"""The shoe station's sole (``twin.scenes.shoe``: a men's EU 42 outsole, 12 mm thick). Its centroid
(``shapes.flat_centre``): the area-weighted mean of its top surface's points across, and their median
height lowered by half its thickness (6 mm)."""
BOX = ObjectClass("box", "cuboid", (0.20, 0.15, 0.12))
"""A task's parts box (cardboard or plain; ``scenes.Randomisation.box_sizes_m``), ``size_m`` the largest
of its sizes. Its centroid (``shapes.cuboid_centre``): the area-weighted mean of its top face's points
across, and halfway between that face and the bench top in height (the box's height is its top's
height above the bench)."""
CLASSES = {c.name: c for c in (APPLE, SHOE_SOLE, BOX)}
"""Every class a detector here knows, by name."""


@dataclass(frozen=True)
class InputNormalisation:
    """How a frame becomes the network's input (``network_input``); saved with the model."""

    rgb_mean: float = 0.5
    """Subtracted from each colour channel scaled to [0, 1]."""
    rgb_std: float = 0.25
    """The colour channels are then divided by this."""
    height_min_m: float = -0.05
    """Heights above the bench below this are clipped to it (the floor, beside the bench), m."""
    height_max_m: float = 0.25
    """Heights above this are clipped to it (the robot, the worker's body), m."""
    height_scale_m: float = 0.05
    """The clipped height is divided by this."""

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> InputNormalisation:
        known = {f.name for f in fields(cls)}
        if set(d) - known:
            raise ValueError(f"unknown normalisation fields {sorted(set(d) - known)} (known: {sorted(known)})")
        return cls(**{k: float(v) for k, v in d.items()})


def height_above_bench(depth_mm: np.ndarray, info: CameraInfo, table_height_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(H, W) height of each pixel's surface above the bench top (m; 0 where no reading), the (H, W, 3)
    world points (m) and the (H, W) mask of pixels with a reading."""
    world, valid = back_project(depth_mm, info)
    height = np.where(valid, world[..., 2] - table_height_m, 0.0)
    return height, world, valid


def network_input(rgb: np.ndarray, height_m: np.ndarray, valid: np.ndarray, norm: InputNormalisation) -> np.ndarray:
    """The (5, H, W) float32 input of one frame: colour (H, W, 3) uint8, height above the bench (H, W)
    m and the depth-reading mask (H, W) bool, as ``norm`` says."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"colour image must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if rgb.shape[:2] != height_m.shape or height_m.shape != valid.shape:
        raise ValueError(f"colour {rgb.shape[:2]} and depth {height_m.shape} images must be registered")
    out = np.empty((INPUT_CHANNELS, *height_m.shape), dtype=np.float32)
    out[:3] = (np.moveaxis(rgb, 2, 0).astype(np.float32) / 255.0 - norm.rgb_mean) / norm.rgb_std
    out[3] = np.clip(height_m, norm.height_min_m, norm.height_max_m) / norm.height_scale_m
    out[4] = valid
    return out


@dataclass(frozen=True)
class Peak:
    """One decoded heatmap peak: its class (index), score and box in image pixels (u0, v0, u1, v1),
    pixel u spanning [u, u + 1)."""

    class_index: int
    score: float
    centre_px: tuple[float, float]
    box_px: tuple[float, float, float, float]


def local_maxima(heatmap: np.ndarray) -> np.ndarray:
    """(C, h, w) bool: the cells equal to the largest value of their 3 x 3 neighbourhood (a 3 x 3 max
    pool with stride 1), per class."""
    padded = np.pad(heatmap, ((0, 0), (1, 1), (1, 1)), constant_values=-np.inf)
    h, w = heatmap.shape[1:]
    neighbourhood = np.max([padded[:, i:i + h, j:j + w] for i in range(3) for j in range(3)], axis=0)
    return heatmap >= neighbourhood


def decode(heatmap: np.ndarray, box: np.ndarray, threshold: float, stride: int = STRIDE) -> list[Peak]:
    """The peaks of one frame's ``heatmap`` (C, h, w) in [0, 1] that reach ``threshold``, strongest first,
    with the boxes of ``box`` (4, h, w): offset of the centre in its cell (x, y) and width, height, in
    cells. A cell (row i, column j) covers pixels [stride * j, stride * (j + 1)) across."""
    if heatmap.ndim != 3 or box.shape != (4, *heatmap.shape[1:]):
        raise ValueError(f"heatmap must be (C, h, w) and box (4, h, w), got {heatmap.shape} and {box.shape}")
    peaks = local_maxima(heatmap) & (heatmap >= threshold)
    out = []
    for c, i, j in zip(*np.nonzero(peaks), strict=True):
        ox, oy, bw, bh = (float(v) for v in box[:, i, j])
        u, v = (j + ox) * stride, (i + oy) * stride
        half_w, half_h = max(bw, 0.0) * stride / 2, max(bh, 0.0) * stride / 2
        out.append(Peak(int(c), float(heatmap[c, i, j]), (u, v), (u - half_w, v - half_h, u + half_w, v + half_h)))
    out.sort(key=lambda p: -p.score)
    return out


@dataclass
class LearnedConfig:
    model_dir: str = ""
    """The model folder (``model.onnx``, ``model.json``); empty: the shipped one (``services/perception/model``)."""
    peak_threshold: float = 0.5
    """Heatmap peaks below this are not objects (the service's ``min_confidence`` applies after)."""
    box_margin_px: int = 2
    """Pixels added around a detection's box on each side when its depth pixels are gathered."""
    min_height_m: float = 0.006
    """Pixels lower than this above the bench top are the bench (depth noise, area markings), m."""
    max_height_margin_m: float = 0.015
    """Pixels higher than the object's top by more than this are something over it (a hand, a link), m."""
    min_points: int = 3
    """A detection with fewer depth pixels of its box in its height band is dropped (it cannot be placed in 3D)."""
    inlier_m: float = 0.005
    """Pixels around the box farther than this from the first fitted sphere's surface are not the object's, m."""
    top_tolerance_m: float = 0.008
    """A box's pixels within this of its top are its top face (``shapes.top_face``), m."""
    flat_min_length: float = 0.75
    """A flat object is placed only when its region's footprint is at least this share of its class's
    length (a sole partly hidden, by the robot's body, say, would be placed at the middle of its part in
    view); the footprint of the pixels' centres is about a pixel (1.2 cm at the cell's camera) short."""
    cuboid_min_width: float = 0.6
    """A box is placed only when its top face's footprint is at least this share of its class's width
    across (the smallest box is 12 cm across, 0.8 of the class's 15)."""
    threads: int = 1
    """onnxruntime's threads (intra-op)."""

    def __post_init__(self) -> None:
        if not 0 < self.peak_threshold < 1:
            raise ValueError(f"peak_threshold must be in (0, 1), got {self.peak_threshold}")
        if self.box_margin_px < 0 or self.min_height_m < 0 or self.max_height_margin_m < 0 or not self.inlier_m > 0 \
                or not self.top_tolerance_m > 0:
            raise ValueError("box_margin_px, min_height_m and max_height_margin_m must be >= 0, inlier_m and "
                             "top_tolerance_m above 0")
        if not (0 <= self.flat_min_length <= 1 and 0 <= self.cuboid_min_width <= 1):
            raise ValueError("flat_min_length and cuboid_min_width must be in [0, 1]")
        if self.min_points < 3 or self.threads < 1:
            raise ValueError("min_points must be at least 3 (a sphere fit) and threads at least 1")

    def folder(self) -> Path:
        return Path(self.model_dir) if self.model_dir else DEFAULT_MODEL_DIR


@dataclass
class ModelMeta:
    """``model.json``: what the ONNX graph detects, how its input is made, and how it was made."""

    classes: list[ObjectClass]
    normalisation: InputNormalisation = field(default_factory=InputNormalisation)
    stride: int = STRIDE
    training: dict[str, Any] = field(default_factory=dict)
    """The command and seed that trained it, its data, settings and validation scores."""

    def to_dict(self) -> dict[str, Any]:
        return {"format": MODEL_FORMAT, "classes": [asdict(c) for c in self.classes],
                "normalisation": asdict(self.normalisation), "stride": self.stride,
                "onnx": {"file": ONNX_FILE, "input": ONNX_INPUT, "outputs": [ONNX_HEATMAP, ONNX_BOX]},
                "training": self.training}  # fmt: skip

    @classmethod
    def load(cls, path: str | Path) -> ModelMeta:
        d = json.loads(Path(path).read_text())
        if d.get("format") != MODEL_FORMAT:
            raise ValueError(f"{path}: format {d.get('format')!r}, expected {MODEL_FORMAT!r}")
        if int(d["stride"]) != STRIDE:
            raise ValueError(f"{path}: stride {d['stride']}; this detector decodes stride {STRIDE}")
        return cls(classes=[ObjectClass.from_dict(c) for c in d["classes"]],
                   normalisation=InputNormalisation.from_dict(d["normalisation"]), stride=int(d["stride"]),
                   training=d.get("training", {}))  # fmt: skip


class Located(NamedTuple):
    centre_m: np.ndarray
    """(3,) the object's 3D centre, world, m."""
    size_m: tuple[float, float, float]
    """Its length, width and height, m: the class's, or a box's as measured."""


def locate(peak: Peak, cls: ObjectClass, world: np.ndarray, valid: np.ndarray, height_m: np.ndarray,
           eye_m: np.ndarray, config: LearnedConfig) -> Located | None:
    """Where the object of ``peak`` is in 3D, by its class's shape, or None when it cannot be placed (too
    few pixels in its class's height band, or none that a sphere fits).

    A sphere: a sphere of the class's radius fitted to the depth pixels of its box that lie in the
    class's height band, then fitted again to those of the box widened by ``config.box_margin_px`` that
    lie within ``config.inlier_m`` of that first sphere's surface (the pixels of the box alone may miss
    part of the object; the wider window may hold the walls of a buffer or the edge of a box beside it).
    A flat object or a box: the band's pixels of the box widened by half its size (or
    ``config.box_margin_px`` if more), connected in the image, that hold the peak's centre (else those
    with most pixels in the box), placed by ``shapes.flat_centre`` or ``shapes.cuboid_centre`` (the top
    face within ``config.top_tolerance_m`` of the top) when they show most of the object
    (``config.flat_min_length``, ``config.cuboid_min_width``): a part of it in view has its own middle."""
    h, w = valid.shape
    u0, v0, u1, v1 = peak.box_px

    def window(margin: int) -> tuple[slice, slice]:
        return (slice(max(0, int(np.floor(v0)) - margin), min(h, int(np.ceil(v1)) + margin)),
                slice(max(0, int(np.floor(u0)) - margin), min(w, int(np.ceil(u1)) + margin)))  # fmt: skip

    def band(rows: slice, cols: slice) -> np.ndarray:
        z = height_m[rows, cols]
        return valid[rows, cols] & (z >= config.min_height_m) & (z <= cls.height_m + config.max_height_margin_m)

    if cls.shape != "sphere":
        # A region is gathered whole: a box from the network a quarter off its object still holds all of it.
        grow = max(config.box_margin_px, int(np.ceil(max(u1 - u0, v1 - v0) / 2)))
        return _locate_region(peak, cls, world, height_m, eye_m, window(grow), window(0), band, config)

    def fit(points: np.ndarray) -> np.ndarray | None:
        # A few pixels nearly in a line leave the fit free to run off: a centre farther from its points
        # than the sphere's diameter is no fit.
        centre, _ = fit_sphere(points, cls.radius_m, eye_m)
        far = np.linalg.norm(centre - points.mean(axis=0))
        return centre if np.isfinite(far) and far <= 2 * cls.radius_m else None

    core_window = window(0)
    core = world[core_window][band(*core_window)]
    if len(core) < config.min_points:
        return None
    centre = fit(core)
    if centre is None:
        return None
    wide = window(config.box_margin_px)
    around = world[wide][band(*wide)]
    near = around[np.abs(np.linalg.norm(around - centre, axis=1) - cls.radius_m) <= config.inlier_m]
    refined = fit(near) if len(near) >= config.min_points else None
    return Located(centre if refined is None else refined, cls.size_m)


def _locate_region(peak: Peak, cls: ObjectClass, world: np.ndarray, height_m: np.ndarray, eye_m: np.ndarray,
                   wide: tuple[slice, slice], core: tuple[slice, slice], band: Any, config: LearnedConfig) -> Located | None:
    """``locate`` for a flat object or a box (see there)."""
    mask = band(*wide)
    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    if n < 2:
        return None
    r, c = int(peak.centre_px[1]) - wide[0].start, int(peak.centre_px[0]) - wide[1].start
    k = int(labels[r, c]) if 0 <= r < labels.shape[0] and 0 <= c < labels.shape[1] else 0
    if k == 0:
        inner = labels[core[0].start - wide[0].start:core[0].stop - wide[0].start,
                       core[1].start - wide[1].start:core[1].stop - wide[1].start]  # fmt: skip
        counts = np.bincount(inner.ravel(), minlength=n)[1:]
        if counts.max() == 0:
            return None
        k = int(np.argmax(counts)) + 1
    region = labels == k
    if region.sum() < config.min_points:
        return None
    points, heights = world[wide][region], height_m[wide][region]
    if cls.shape == "flat":
        if footprint(points).length_m < config.flat_min_length * cls.size_m[0]:
            return None
        centre, _ = flat_centre(points, cls.height_m, eye_m)
        return Located(centre, cls.size_m)
    table = float(np.median(points[:, 2] - heights))
    centre, face, tall = cuboid_centre(points, table, config.top_tolerance_m, eye_m)
    if face.sum() < config.min_points:
        return None
    f = footprint(points[face])
    if f.width_m < config.cuboid_min_width * cls.size_m[1]:
        return None
    return Located(centre, (f.length_m, f.width_m, tall))


class LearnedDetector:
    """Objects in one RGB-D frame by the trained network (see the module's doc); ``detect`` returns them
    without ids (-1), as ``ClassicalDetector`` does."""

    name = "learned"

    def __init__(self, layout: Layout, config: LearnedConfig | None = None):
        import onnxruntime as ort

        self.layout = layout
        self.config = config or LearnedConfig()
        folder = self.config.folder()
        onnx_path, meta_path = folder / ONNX_FILE, folder / META_FILE
        missing = [str(p) for p in (onnx_path, meta_path) if not p.is_file()]
        if missing:
            raise FileNotFoundError(f"the learned detector's model is incomplete: no {', '.join(missing)} "
                                    f"(hrcell perception train writes it)")  # fmt: skip
        self.meta = ModelMeta.load(meta_path)
        options = ort.SessionOptions()
        options.intra_op_num_threads = self.config.threads
        options.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(onnx_path), options, providers=["CPUExecutionProvider"])

    @property
    def classes(self) -> list[ObjectClass]:
        return self.meta.classes

    def run_network(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The heatmap (C, h, w) and box channels (4, h, w) of one (5, H, W) input."""
        heatmap, box = self.session.run([ONNX_HEATMAP, ONNX_BOX], {ONNX_INPUT: x[None]})
        return heatmap[0], box[0]

    def detect(self, rgb: np.ndarray, depth_mm: np.ndarray, info: CameraInfo) -> list[DetectedObject]:
        if rgb.shape[:2] != depth_mm.shape:
            raise ValueError(f"colour {rgb.shape[:2]} and depth {depth_mm.shape} images must be registered")
        height, world, valid = height_above_bench(depth_mm, info, self.layout.table_height_m)
        heatmap, box = self.run_network(network_input(rgb, height, valid, self.meta.normalisation))
        eye = np.asarray(info.camera_to_parent.position_m, float)
        return objects_from_outputs(heatmap, box, self.meta.classes, world, valid, height, eye, self.config)


def objects_from_outputs(heatmap: np.ndarray, box: np.ndarray, classes: list[ObjectClass], world: np.ndarray,
                         valid: np.ndarray, height_m: np.ndarray, eye_m: np.ndarray, config: LearnedConfig
                         ) -> list[DetectedObject]:
    """The objects of one frame from the network's outputs (``decode``) placed in 3D (``locate``), with
    ids -1; ``world``, ``valid`` and ``height_m`` as ``height_above_bench`` gives them."""
    h, w = valid.shape
    out = []
    for peak in decode(heatmap, box, config.peak_threshold):
        cls = classes[peak.class_index]
        found = locate(peak, cls, world, valid, height_m, eye_m, config)
        if found is None:
            continue
        u0, v0, u1, v1 = peak.box_px
        out.append(DetectedObject(
            object_id=-1, class_name=cls.name, confidence=peak.score,
            box_px=(max(0.0, u0), max(0.0, v0), min(float(w), u1), min(float(h), v1)),
            centroid_m=tuple(float(v) for v in found.centre_m), size_m=tuple(float(v) for v in found.size_m),
        ))  # fmt: skip
    return out
