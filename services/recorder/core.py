"""Turns proto messages into rerun entities. Consumes any proto message; produces rerun log calls.

Entity paths mirror frames: spatial data under ``world/...`` (z up, metres), the cell's state under
``cell/...``. Two timelines: ``capture_time`` (the header's capture timestamp) and ``sim_step`` when the
data comes from the twin. Static things (view coordinates, camera intrinsics) are logged once.
"""

from __future__ import annotations

import functools
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import rerun as rr

import proto
from proto import topics

# Bones of the body skeleton, as pairs of BODY_JOINTS names.
BONES: tuple[tuple[str, str], ...] = (
    ("spine_base", "spine_mid"), ("spine_mid", "spine_shoulder"), ("spine_shoulder", "neck"),
    ("neck", "head"),
    ("spine_shoulder", "shoulder_left"), ("shoulder_left", "elbow_left"), ("elbow_left", "wrist_left"),
    ("wrist_left", "hand_left"), ("hand_left", "hand_tip_left"), ("wrist_left", "thumb_left"),
    ("spine_shoulder", "shoulder_right"), ("shoulder_right", "elbow_right"),
    ("elbow_right", "wrist_right"), ("wrist_right", "hand_right"), ("hand_right", "hand_tip_right"),
    ("wrist_right", "thumb_right"),
    ("spine_base", "hip_left"), ("hip_left", "knee_left"), ("knee_left", "ankle_left"),
    ("ankle_left", "foot_left"),
    ("spine_base", "hip_right"), ("hip_right", "knee_right"), ("knee_right", "ankle_right"),
    ("ankle_right", "foot_right"),
)  # fmt: skip

TRACKED_RGB, INFERRED_RGB = (80, 200, 120), (230, 160, 40)
"""Colours of a skeleton's joints: tracked, and inferred (occluded)."""


@functools.lru_cache(maxsize=8)
def _bone_index(names: tuple[str, ...]) -> np.ndarray:
    """(bones, 2) indices into ``names`` of the bones whose two joints are there."""
    at = {n: i for i, n in enumerate(names)}
    return np.array([(at[a], at[b]) for a, b in BONES if a in at and b in at], dtype=np.intp).reshape(-1, 2)


SCALAR_FLUSH_S = 1.0
"""Time series samples are sent to the recording in batches at least this often (s)."""


class _Series:
    """Buffered samples of one time series entity."""

    def __init__(self) -> None:
        self.clear()

    def clear(self) -> None:
        self.capture_ns: list[int] = []
        self.steps: list[int | None] = []
        self.log_ns: list[int] = []
        self.values: list[np.ndarray] = []
        self.rows = 0


_IMAGE_TYPES = (proto.Image, proto.DepthImage, proto.SegmentationImage, proto.RgbdFrame)


class RerunLogger:
    """Logs each proto message it is given to a rerun RecordingStream."""

    def __init__(self, rec: rr.RecordingStream, image_rate_hz: float = 5.0, scalar_flush_s: float = SCALAR_FLUSH_S):
        self.rec = rec
        self.scalar_flush_s = scalar_flush_s
        self._series: dict[str, _Series] = {}
        self._flushed_at = time.monotonic()
        self._time: tuple[int, int | None] = (0, None)  # the message being logged: capture time (ns), sim step
        self._time_due = False  # the message's times are not yet set on the recording
        self._labels: dict[str, tuple[str, ...]] = {}  # entity -> the point labels last logged (they persist)
        self.image_period_s = 1.0 / image_rate_hz if image_rate_hz > 0 else 0.0
        self.logged = 0
        self._lock = threading.Lock()
        self._last_image: dict[str, float] = {}
        self._static_cameras: dict[str, Any] = {}
        self._last_text: dict[str, str] = {}
        self._areas: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # bench area -> (min, max) corners, from the scene
        self._drawn_intent: dict[str, str] = {}  # hand -> the area drawn as its destination
        self._handlers: dict[type, Callable[[str, Any], None]] = {
            proto.Image: self._image,
            proto.DepthImage: self._depth,
            proto.SegmentationImage: self._segmentation,
            proto.RgbdFrame: self._rgbd,
            proto.CameraInfo: self._camera_info,
            proto.Skeleton: self._skeleton,
            proto.HandKeypoints: self._hand_keypoints,
            proto.DetectedObjects: self._objects,
            proto.HandIntent: self._intent,
            proto.SafetyState: self._safety,
            proto.JointState: self._joint_state,
            proto.JointCommand: self._joint_command,
            proto.GripperState: self._gripper_state,
            proto.GripperCommand: self._gripper_command,
            proto.Trajectory: self._trajectory,
            proto.ArmStatus: self._arm_status,
            proto.GraspPoints: self._grasp_points,
            proto.TaskStatus: self._task_status,
            proto.CollisionEvent: self._collision,
            proto.EStopEvent: self._estop,
            proto.ResetEvent: self._reset,
            proto.Health: self._health,
            proto.Clock: self._clock,
            proto.SceneState: self._scene,
            proto.StepDone: self._step_done,
        }
        # Every message a stream carries has a view; query requests and replies are not published.
        missing = {s.type for s in topics.STREAMS.values()} - set(self._handlers)
        if missing:
            raise RuntimeError(f"the recorder has no view for {sorted(c.__name__ for c in missing)}")
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def log(self, key: str, msg: proto.Message) -> bool:
        """Log one message received on ``key``; False when it was thinned out (images above the rate)."""
        if isinstance(msg, _IMAGE_TYPES) and not self._due(key):
            return False
        header = getattr(msg, "header", None)
        with self._lock:
            if header is not None:
                self._time = (header.capture_time_ns, header.sim_step)
            self._time_due = header is not None
            self._handlers[type(msg)](key, msg)
            self.logged += 1
            if time.monotonic() - self._flushed_at >= self.scalar_flush_s:
                self._send_series()
        return True

    def _log(self, path: str, *entity, **kw) -> None:
        """``rec.log`` at the current message's times: they are set on the recording (for this thread, as
        rerun keeps them) at its first entity only, since most messages give time series samples alone,
        which carry their times with them (``_scalar``)."""
        if self._time_due:
            capture_ns, step = self._time
            self.rec.set_time("capture_time", timestamp=np.datetime64(capture_ns, "ns"))
            if step is not None:
                self.rec.set_time("sim_step", sequence=step)
            self._time_due = False
        self.rec.log(path, *entity, **kw)

    def flush(self) -> None:
        """Send the time series still buffered and flush the recording (call before closing it)."""
        with self._lock:
            self._send_series()
        self.rec.flush()

    def _scalar(self, path: str, values) -> None:
        """One sample of a time series at the current message's times. Samples are buffered and sent
        as columns (``rr.send_columns``), at most ``scalar_flush_s`` later: the same data as one
        ``rr.log`` a sample, for a fraction of the CPU (joint states come at 100-250 Hz an arm)."""
        series = self._series.get(path)
        if series is None:
            series = self._series[path] = _Series()
        capture_ns, step = self._time
        if series.rows and (step is None) != (series.steps[-1] is None):
            self._send(path, series)  # a batch has one set of timelines
        series.capture_ns.append(capture_ns)
        series.steps.append(step)
        series.log_ns.append(time.time_ns())
        row = np.atleast_1d(np.asarray(values, dtype=np.float64))
        series.values.append(row)
        series.rows += 1

    def _send_series(self) -> None:
        for path, series in self._series.items():
            if series.rows:
                self._send(path, series)
        self._flushed_at = time.monotonic()

    def _send(self, path: str, series: _Series) -> None:
        indexes = [
            rr.TimeColumn("capture_time", timestamp=np.asarray(series.capture_ns, dtype="datetime64[ns]")),
            rr.TimeColumn("log_time", timestamp=np.asarray(series.log_ns, dtype="datetime64[ns]")),
        ]
        if series.steps[0] is not None:
            indexes.append(rr.TimeColumn("sim_step", sequence=np.asarray(series.steps, dtype=np.int64)))
        lengths = [len(v) for v in series.values]
        columns = rr.Scalars.columns(scalars=np.concatenate(series.values)).partition(lengths)
        rr.send_columns(path, indexes=indexes, columns=columns, recording=self.rec)
        series.clear()

    def _due(self, key: str) -> bool:
        if self.image_period_s <= 0:
            return True
        now = time.monotonic()
        with self._lock:
            if now - self._last_image.get(key, -1e9) < self.image_period_s:
                return False
            self._last_image[key] = now
        return True

    def _text_on_change(self, path: str, text: str, level: str = rr.TextLogLevel.INFO) -> None:
        if self._last_text.get(path) != text:
            self._last_text[path] = text
            self._log(path, rr.TextLog(text, level=level))

    # --- sensors
    @staticmethod
    def _camera(camera_id: str) -> str:
        return f"world/cameras/{camera_id}"

    def _image(self, key: str, m: proto.Image) -> None:
        self._log(f"{self._camera(m.camera_id)}/image/rgb", rr.Image(m.array()))

    def _depth(self, key: str, m: proto.DepthImage) -> None:
        self._log(f"{self._camera(m.camera_id)}/image/depth", rr.DepthImage(m.array(), meter=1000.0))

    def _segmentation(self, key: str, m: proto.SegmentationImage) -> None:
        path = f"{self._camera(m.camera_id)}/image/segmentation"
        if m.labels:
            self._log(path, rr.AnnotationContext([(label.id, label.class_name) for label in m.labels]), static=True)
        self._log(path, rr.SegmentationImage(m.array()))

    def _rgbd(self, key: str, m: proto.RgbdFrame) -> None:
        cam = self._camera(m.camera_id)
        self._log(f"{cam}/image/rgb", rr.Image(m.rgb_array()))
        self._log(f"{cam}/image/depth", rr.DepthImage(m.depth_array(), meter=1000.0))

    def _camera_info(self, key: str, m: proto.CameraInfo) -> None:
        cam = self._camera(m.camera_id)
        state = (m.fx_px, m.fy_px, m.cx_px, m.cy_px, m.width_px, m.height_px, m.camera_to_parent)
        if self._static_cameras.get(cam) == state:
            return
        self._static_cameras[cam] = state
        pose = m.camera_to_parent
        self._log(
            cam,
            rr.Transform3D(translation=pose.position_m, quaternion=rr.Quaternion(xyzw=pose.orientation_xyzw)),
            static=True,
        )
        self._log(
            f"{cam}/image",
            rr.Pinhole(image_from_camera=m.matrix(), width=m.width_px, height=m.height_px, camera_xyz=rr.ViewCoordinates.RDF),
            static=True,
        )

    def _skeleton(self, key: str, m: proto.Skeleton) -> None:
        if not m.joints:
            return
        names = tuple(j.name for j in m.joints)
        xyz = np.array([j.xyz_m for j in m.joints], dtype=np.float32)
        colors = np.where(np.array([j.tracked for j in m.joints])[:, None], TRACKED_RGB, INFERRED_RGB).astype(np.uint8)
        base = f"world/human/{m.body_id}"
        self._log(f"{base}/joints", rr.Points3D(xyz, radii=0.02, colors=colors, labels=self._new_labels(f"{base}/joints", names)))
        bones = _bone_index(names)
        if len(bones):
            self._log(f"{base}/bones", rr.LineStrips3D(xyz[bones], radii=0.01))

    def _hand_keypoints(self, key: str, m: proto.HandKeypoints) -> None:
        if m.keypoints:
            xyz = np.array([k.xyz_m for k in m.keypoints], dtype=np.float32)
            path = f"world/human/hands/{m.hand}"
            self._log(path, rr.Points3D(xyz, radii=0.006, labels=self._new_labels(path, tuple(k.name for k in m.keypoints))))

    def _new_labels(self, path: str, names: tuple[str, ...]) -> list[str] | None:
        """The points' labels when they differ from those last logged on ``path``, else None: a label
        logged once stays with the entity's points until others are logged."""
        if self._labels.get(path) == names:
            return None
        self._labels[path] = names
        return list(names)

    # --- perception and intent
    def _objects(self, key: str, m: proto.DetectedObjects) -> None:
        labels = [f"{o.class_name} {o.confidence:.2f}" for o in m.objects]
        centroids = np.array([o.centroid_m for o in m.objects], dtype=np.float32).reshape(-1, 3)
        self._log(f"world/objects/{m.detector}", rr.Points3D(centroids, radii=0.02, labels=labels))
        boxes = np.array([o.box_px for o in m.objects], dtype=np.float32).reshape(-1, 4)
        self._log(
            f"{self._camera(m.camera_id)}/image/detections",
            rr.Boxes2D(array=boxes, array_format=rr.Box2DFormat.XYXY, labels=labels),
        )

    def _intent(self, key: str, m: proto.HandIntent) -> None:
        base = f"cell/intent/{m.hand}"
        n = len(m.areas)
        if m.probabilities and n and len(m.probabilities) == m.horizon_steps * n:
            last = np.asarray(m.probabilities, dtype=np.float64).reshape(m.horizon_steps, n)[-1]
            for area, p in zip(m.areas, last, strict=True):
                self._scalar(f"{base}/p_final/{area}", float(p))
        self._text_on_change(f"{base}/squeezed", f"{m.hand}: {m.squeezed} (now {m.current_area})")
        self._draw_destination(m.hand, m.squeezed)

    def _draw_destination(self, hand: str, label: str) -> None:
        """The hand's predicted destination as a box over its bench area (B: both halves, BL and BR), in
        the hand's colour; nothing while it is non-collaborative or unknown, or before the scene came."""
        if self._drawn_intent.get(hand) == label:
            return
        parts = [c for name, c in self._areas.items() if name == label or (len(label) == 1 and name[:1] == label)]
        path = f"world/intent/{hand}"
        if not parts:
            if hand in self._drawn_intent:
                self._log(path, rr.Clear(recursive=True))
                del self._drawn_intent[hand]
            return
        lo = np.min([c[0] for c in parts], axis=0)
        hi = np.max([c[1] for c in parts], axis=0)
        colour = (60, 140, 255) if hand == "left" else (255, 150, 40)
        self._log(path, rr.Boxes3D(centers=[(lo + hi) / 2], half_sizes=[(hi - lo) / 2 + [0.0, 0.0, 0.02]],
                                      colors=[colour], labels=[f"{hand} -> {label}"]))  # fmt: skip
        self._drawn_intent[hand] = label

    # --- safety and task
    def _safety(self, key: str, m: proto.SafetyState) -> None:
        for a in m.arms:
            base = f"cell/safety/{a.arm}"
            self._scalar(f"{base}/min_distance_m", a.min_distance_m)
            self._scalar(f"{base}/protective_distance_m", a.protective_distance_m)
            self._scalar(f"{base}/virtual_force_n", a.virtual_force_n)
            self._scalar(f"{base}/speed_scale", a.speed_scale)
            level = rr.TextLogLevel.WARN if a.flag != proto.Flag.GO else rr.TextLogLevel.INFO
            self._text_on_change(f"{base}/flag", f"{a.arm}: {a.flag} {a.level} {a.reason}".strip(), level)
            if a.closest_points_m is not None:
                self._log(f"world/safety/{a.arm}/closest", rr.LineStrips3D(np.array([a.closest_points_m], dtype=np.float32), radii=0.005))

    def _task_status(self, key: str, m: proto.TaskStatus) -> None:
        for a in m.arms:
            base = f"cell/task/{a.arm}"
            self._scalar(f"{base}/phase", a.phase)
            self._scalar(f"{base}/buffer_count", a.buffer_count)
        self._scalar("cell/task/objects_remaining", m.objects_remaining)

    # --- robot
    def _joint_state(self, key: str, m: proto.JointState) -> None:
        if m.position_rad:
            self._scalar(f"cell/robot/{m.arm}/position_rad", m.position_rad)
        if m.effort_nm:
            self._scalar(f"cell/robot/{m.arm}/effort_nm", m.effort_nm)

    def _joint_command(self, key: str, m: proto.JointCommand) -> None:
        values = m.position_rad if m.mode == "position" else m.velocity_rad_s
        if values:
            self._scalar(f"cell/robot/{m.arm}/command_{m.mode}", values)

    def _arm_status(self, key: str, m: proto.ArmStatus) -> None:
        base = f"cell/robot/{m.arm}/execution"
        self._scalar(f"{base}/speed_scale", m.speed_scale)
        self._scalar(f"{base}/progress_s", m.progress_s)
        self._text_on_change(f"{base}/state", f"{m.state}{': ' + m.reason if m.reason else ''}")

    def _gripper_state(self, key: str, m: proto.GripperState) -> None:
        self._scalar(f"cell/robot/{m.arm}/gripper/width_m", m.width_m)
        self._scalar(f"cell/robot/{m.arm}/gripper/force_n", m.force_n)

    def _gripper_command(self, key: str, m: proto.GripperCommand) -> None:
        self._scalar(f"cell/robot/{m.arm}/gripper/command_width_m", m.width_m)

    def _trajectory(self, key: str, m: proto.Trajectory) -> None:
        self._log(
            f"cell/robot/{m.arm}/trajectory",
            rr.TextLog(f"{m.planner or 'trajectory'}: {len(m.points)} points over {m.duration_s:.2f} s"),
        )
        if len(m.tool_path_m) >= 2:  # the newest plan replaces the one before in the view
            self._log(f"world/robot/{m.arm}/planned_path", rr.LineStrips3D([m.tool_path_m], radii=0.004))

    def _grasp_points(self, key: str, m: proto.GraspPoints) -> None:
        if not m.points:
            return
        base = f"world/objects/{m.object_class}_{m.object_id}/grasp_{m.source}"
        origins = np.array([p.position_m for p in m.points], dtype=np.float32)
        normals = np.array([p.normal for p in m.points], dtype=np.float32) * 0.03
        self._log(f"{base}/points", rr.Points3D(origins, radii=0.004))
        self._log(f"{base}/normals", rr.Arrows3D(origins=origins, vectors=normals))

    # --- events and system
    def _collision(self, key: str, m: proto.CollisionEvent) -> None:
        self._log("world/events/collisions", rr.Points3D([m.position_m], radii=0.03, colors=[(230, 40, 40)]))
        self._log(
            "cell/events",
            rr.TextLog(f"collision {m.human_link} - {m.robot_link} ({m.impulse_n_s:.3f} N s)", level=rr.TextLogLevel.WARN),
        )

    def _estop(self, key: str, m: proto.EStopEvent) -> None:
        word = "engaged" if m.engaged else "released"
        self._log("cell/events", rr.TextLog(f"e-stop {word} by {m.header.source}: {m.reason}", level=rr.TextLogLevel.ERROR))

    def _reset(self, key: str, m: proto.ResetEvent) -> None:
        what = (f"run {m.run} begins" if m.reason == "start" else f"run {m.run - 1} over, run {m.run} begins" if m.finished
                else f"run {m.run} goes on" if m.run else "")  # fmt: skip
        self._log("cell/events", rr.TextLog(f"reset ({m.reason}){': ' + what if what else ''}"))

    def _health(self, key: str, m: proto.Health) -> None:
        base = f"cell/services/{m.service}"
        self._scalar(f"{base}/messages_out", m.messages_out)
        self._scalar(f"{base}/rejected", m.rejected)
        level = rr.TextLogLevel.ERROR if m.state == proto.LifecycleState.ERROR else rr.TextLogLevel.INFO
        self._text_on_change(f"{base}/state", f"{m.service}: {m.state} {m.detail}".strip(), level)

    def _scene(self, key: str, m: proto.SceneState) -> None:
        """Boxes as boxes, spheres as points with radii, capsules and segments as thick lines."""
        groups: dict[str, list[proto.Shape]] = {}
        for shape in m.shapes:
            groups.setdefault(shape.group, []).append(shape)
            if shape.group == "areas" and shape.kind == proto.ShapeKind.BOX and shape.name.startswith("area_"):
                centre, half = np.asarray(shape.pose.position_m, float), np.asarray(shape.size_m, float)
                self._areas[shape.name[len("area_"):]] = (centre - half, centre + half)
        for group, shapes in groups.items():
            path = f"world/scene/{group}"
            boxes = [sh for sh in shapes if sh.kind == proto.ShapeKind.BOX]
            if boxes:
                self._log(
                    f"{path}/boxes",
                    rr.Boxes3D(
                        centers=[b.pose.position_m for b in boxes],
                        half_sizes=[b.size_m for b in boxes],
                        quaternions=[rr.Quaternion(xyzw=b.pose.orientation_xyzw) for b in boxes],
                        colors=[b.color_rgba for b in boxes],
                        fill_mode=rr.components.FillMode.Solid,
                    ),
                    static=m.static,
                )
            spheres = [sh for sh in shapes if sh.kind == proto.ShapeKind.SPHERE]
            if spheres:
                self._log(
                    f"{path}/spheres",
                    rr.Points3D([sp.pose.position_m for sp in spheres], radii=[sp.size_m[0] for sp in spheres],
                                colors=[sp.color_rgba for sp in spheres], labels=[sp.name for sp in spheres]),
                    static=m.static,
                )  # fmt: skip
            lines, radii, colors = [], [], []
            for sh in shapes:
                if sh.kind == proto.ShapeKind.SEGMENT and sh.end_m is not None:
                    lines.append([sh.pose.position_m, sh.end_m])
                elif sh.kind == proto.ShapeKind.CAPSULE:
                    centre = np.asarray(sh.pose.position_m)
                    axis = _x_axis(sh.pose.orientation_xyzw) * sh.size_m[1]
                    lines.append([centre - axis, centre + axis])
                else:
                    continue
                radii.append(sh.size_m[0])
                colors.append(sh.color_rgba)
            if lines:
                self._log(f"{path}/links", rr.LineStrips3D(lines, radii=radii, colors=colors), static=m.static)

    def _step_done(self, key: str, m: proto.StepDone) -> None:
        self._scalar(f"cell/lockstep/{m.header.source}", m.step)

    def _clock(self, key: str, m: proto.Clock) -> None:
        self._scalar("cell/clock/real_time_factor", m.real_time_factor)


def _x_axis(xyzw: tuple[float, float, float, float]) -> np.ndarray:
    """The x axis of a rotation given as a unit quaternion (x, y, z, w)."""
    x, y, z, w = xyzw
    return np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])


def cell_key_expr(cell: str | None) -> str:
    """What a recorder subscribes to: the whole cell, or every cell."""
    return topics.cell_pattern(cell)
