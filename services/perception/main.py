"""The perception service: publishes the objects it detects, once for each view of the cell it gets.

Consumes, for the oracle detector, the twin's ``scene/moving`` shapes and the camera's ``camera_info``;
for the classical and the learned ones, the camera's ``rgb`` and ``depth`` images (paired by capture
time) and its ``camera_info``; produces ``objects`` (``DetectedObjects``: class, confidence, 2D box, 3D
centroid in the world frame) of the classes of ``Config.classes``.
"""

from __future__ import annotations

import threading

import proto
from common.service import Service, run_service
from proto import topics
from common.layout import layout as layout_by_name
from services.perception.classical import ClassicalDetector, Tracker
from services.perception.config import NEEDS, PORTS, Config
from services.perception.core import OracleDetector
from services.perception.learned import LearnedDetector


class Perception(Service[Config]):
    ports = PORTS
    Config = Config

    def configure(self) -> None:
        c = self.config
        unwired = [name for name in NEEDS[c.detector] if self.input_key(name) is None]
        if unwired:
            raise ValueError(f"the {c.detector} detector needs the inputs {', '.join(unwired)} wired")
        if c.detector == "oracle":
            self.detector = OracleDetector(c.classes, centroid_sigma_m=c.centroid_sigma_m, miss_rate=c.miss_rate, seed=c.seed)
        elif c.detector == "classical":
            self.detector = ClassicalDetector(layout_by_name(c.layout), c.classical)
            self.tracker = Tracker()
        else:
            self.detector = LearnedDetector(layout_by_name(c.layout), c.learned)
            self.tracker = Tracker()
        self._frames: dict[str, dict[int, proto.Message]] = {"rgb": {}, "depth": {}}
        self._info: proto.CameraInfo | None = None
        self._lock = threading.Lock()
        self._pub = self.bus.publisher(topics.OBJECTS)
        self.detail = f"{self.detector.name} detector"

    def activate(self) -> None:
        self._subs = [self.subscribe_input("camera_info", callback=self._on_info)]
        if self.config.detector == "oracle":
            self._subs.append(self.subscribe_input("scene", callback=self._on_scene))
        else:
            self._subs += [self.subscribe_input("rgb", callback=self._on_image),
                           self.subscribe_input("depth", callback=self._on_image)]

    def deactivate(self) -> None:
        for sub in self._subs:
            if sub is not None:
                sub.close()

    def _on_info(self, key: str, msg: proto.CameraInfo) -> None:
        if msg.camera_id == self.config.camera_id:
            with self._lock:
                self._info = msg

    def _on_scene(self, key: str, msg: proto.SceneState) -> None:
        if msg.static:
            return
        with self._lock:
            objects = [o for o in self.detector.detect(msg, self._info) if o.confidence >= self.config.min_confidence]
        header = proto.Header(capture_time_ns=msg.header.capture_time_ns, sim_step=msg.header.sim_step, frame_id="world")
        self._pub.publish(proto.DetectedObjects(header=header, camera_id=self.config.camera_id,
                                                detector=self.detector.name, objects=objects))  # fmt: skip


    def _on_image(self, key: str, msg: proto.Image | proto.DepthImage) -> None:
        """A colour or depth image; the pair with the same capture time is one RGB-D frame."""
        if msg.camera_id != self.config.camera_id:
            return
        kind = "depth" if isinstance(msg, proto.DepthImage) else "rgb"
        other = "rgb" if kind == "depth" else "depth"
        stamp = msg.header.capture_time_ns
        with self._lock:
            mate = self._frames[other].pop(stamp, None)
            if mate is None:
                self._frames[kind] = {t: m for t, m in self._frames[kind].items() if t > stamp - 1_000_000_000}
                self._frames[kind][stamp] = msg
                return
            info = self._info
        if info is None:
            return  # no intrinsics yet: nothing can be placed in the world
        rgb, depth = (msg, mate) if kind == "rgb" else (mate, msg)
        try:
            found = self.detector.detect(rgb.array(), depth.array(), info)
        except ValueError as exc:
            self.bus.stats.reject(key, f"frame {stamp}: {exc}")
            return
        kept = [o for o in found if o.confidence >= self.config.min_confidence and o.class_name in self.config.classes]
        with self._lock:
            objects = self.tracker.assign(kept, stamp / 1e9)
        header = proto.Header(capture_time_ns=stamp, sim_step=msg.header.sim_step, frame_id="world")
        self._pub.publish(proto.DetectedObjects(header=header, camera_id=self.config.camera_id,
                                                detector=self.detector.name, objects=objects))  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    return run_service(Perception, argv)


if __name__ == "__main__":
    raise SystemExit(main())
