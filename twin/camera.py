"""The camera twin: a fixed RGB-D camera placed like the cell's Kinect V2, rendered by SAPIEN.

Consumes a SAPIEN scene with a render system; produces colour (uint8 RGB), depth (uint16 mm, 0 where
nothing is within range) and per-object segmentation, registered to the same pixels, plus the pinhole
intrinsics and the camera's pose in the world in the optical convention (x right, y down, z forward)
that ``proto.CameraInfo`` uses.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import sapien

from proto import CameraInfo, Header, Pose, SegmentLabel
from twin.camera_config import CameraConfig

SHADER_DIR = Path(__file__).parent / "shaders" / "rgbd"
"""The camera's shader: the project's own, one pass that draws the colour, depth and ids a camera needs
(``twin/shaders/rgbd``). Its pictures are those of SAPIEN's "minimal" shader, pixel for pixel, at less
CPU a frame on lavapipe (``hrcell bench twin``)."""
SAPIEN_MINIMAL_DIR = Path(sapien.__file__).parent / "vulkan_shader" / "minimal"
"""SAPIEN's own "minimal" shader, what the camera's pictures are compared with."""

# SAPIEN's camera frame is x forward, y left, z up; the optical frame is x right, y down, z forward.
_OPTICAL_FROM_SAPIEN = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def look_at(eye: np.ndarray, target: np.ndarray) -> sapien.Pose:
    """A SAPIEN camera pose at ``eye`` looking at ``target`` with the world's z up."""
    forward = np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    left = np.cross([0.0, 0.0, 1.0], forward)
    if np.linalg.norm(left) < 1e-9:
        raise ValueError("the camera cannot look straight up or down with z up")
    left /= np.linalg.norm(left)
    up = np.cross(forward, left)
    m = np.eye(4)
    m[:3, :3] = np.column_stack([forward, left, up])
    m[:3, 3] = eye
    return sapien.Pose(m)


def _quat_xyzw(rotation: np.ndarray) -> tuple[float, float, float, float]:
    w, x, y, z = sapien.Pose(np.block([[rotation, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]])).q
    return (float(x), float(y), float(z), float(w))


@dataclass
class Frame:
    """One capture: colour, depth and segmentation registered to the same pixels."""

    rgb: np.ndarray  # HxWx3 uint8
    depth_mm: np.ndarray  # HxW uint16
    ids: np.ndarray  # HxW uint16, 0 for background
    labels: list[SegmentLabel] = field(default_factory=list)
    waited_s: float = 0.0  # how long the fetch waited for the renderer to finish the picture


class CameraTwin:
    """A SAPIEN camera standing in for the cell's RGB-D camera."""

    def __init__(self, scene: sapien.Scene, config: CameraConfig, shader_dir: Path = SHADER_DIR):
        self.config = config
        self.scene = scene
        # One pass (``SHADER_DIR``): the colour under the ambient and plain lights (no shadows), and
        # the depth and instance ids in one integer target, in mm, as a Kinect reports them.
        self.camera = sapien.render.RenderCameraComponent(config.width_px, config.height_px, str(shader_dir))
        self.camera.set_fovy(config.fovy_rad, compute_x=True)
        self.camera.near, self.camera.far = 0.05, config.far_m + 1.0
        mount = sapien.Entity()
        mount.name = self.camera.name = config.camera_id
        mount.add_component(self.camera)
        scene.add_entity(mount)
        mount.set_pose(look_at(np.array(config.eye_m), np.array(config.target_m)))

    def intrinsics(self) -> np.ndarray:
        """The 3x3 pinhole matrix in the convention of ``CameraInfo`` (and ROS, OpenCV): pixel (u, v)'s
        centre at (u, v). SAPIEN's own matrix puts it at (u + 0.5, v + 0.5) (its principal point is the
        image's middle, ``width / 2``); taken as it is, every back-projected point would lie half a pixel
        off (6 mm at the bench, 2.4 m away, most of it in height on the tilted view)."""
        k = np.asarray(self.camera.get_intrinsic_matrix(), dtype=float).copy()
        k[0, 2] -= 0.5
        k[1, 2] -= 0.5
        return k

    def world_from_optical(self) -> np.ndarray:
        """4x4 pose of the optical frame in the world."""
        m = self.camera.entity.pose.to_transformation_matrix()
        out = np.eye(4)
        out[:3, :3] = m[:3, :3] @ _OPTICAL_FROM_SAPIEN.T
        out[:3, 3] = m[:3, 3]
        return out

    def info(self, header: Header) -> CameraInfo:
        k = self.intrinsics()
        pose = self.world_from_optical()
        return CameraInfo(
            header=header,
            camera_id=self.config.camera_id,
            width_px=self.config.width_px,
            height_px=self.config.height_px,
            fx_px=float(k[0, 0]),
            fy_px=float(k[1, 1]),
            cx_px=float(k[0, 2]),
            cy_px=float(k[1, 2]),
            distortion=[0.0, 0.0, 0.0, 0.0, 0.0],
            depth_range_m=(self.config.near_m, self.config.far_m),
            parent_frame="world",
            camera_to_parent=Pose(
                position_m=tuple(float(v) for v in pose[:3, 3]), orientation_xyzw=_quat_xyzw(pose[:3, :3])
            ),
        )

    def capture(self) -> Frame:
        """Render the scene as it is now (call ``scene.update_render()`` first)."""
        self.start()
        return self.finish()

    def start(self) -> None:
        """Submit a render of the scene as it is now (call ``scene.update_render()`` first); the picture
        is taken from that state even if the scene moves on before :meth:`finish` fetches it. The
        renderer works in its own threads meanwhile, so the caller can step physics in parallel."""
        self.camera.take_picture()

    def finish(self) -> Frame:
        """Wait for the render that :meth:`start` submitted and convert it. The wait holds the Python
        interpreter (SAPIEN keeps the GIL), so a caller with other work fetches once the render is done."""
        t0 = time.perf_counter()
        color = self.camera.get_picture("Color")  # HxWx4 float in [0, 1]; waits for the render
        waited_s = time.perf_counter() - t0
        scaled = color[..., :3] * np.float32(255.0)  # float32 throughout, in place: ~1 ms less a frame
        scaled += np.float32(0.5)
        rgb = np.clip(scaled, 0, 255, out=scaled).astype(np.uint8)
        # x, y, z in mm in the OpenGL camera frame (depth is -z; 0 where nothing was drawn), and the
        # entity's per-scene id
        position_segmentation = self.camera.get_picture("PositionSegmentation")
        depth_mm = -position_segmentation[..., 2]
        near_mm, far_mm = self.config.near_m * 1000.0, self.config.far_m * 1000.0
        valid = (depth_mm >= near_mm) & (depth_mm <= far_mm)
        depth_mm = np.where(valid, depth_mm, 0).astype(np.uint16)
        ids = position_segmentation[..., 3].astype(np.uint16)
        present = set(np.flatnonzero(np.bincount(ids.ravel())).tolist()) - {0}  # 7x np.unique's speed
        labels = [
            SegmentLabel(id=int(e.per_scene_id), class_name=e.name)
            for e in self.scene.entities
            if e.per_scene_id in present
        ]
        return Frame(rgb=rgb, depth_mm=depth_mm, ids=ids, labels=labels, waited_s=waited_s)
