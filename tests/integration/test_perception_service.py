"""The perception service with the learned detector over real Zenoh: fed a rendered held-out scene's colour,
depth and intrinsics, it publishes the apples, shoe soles and boxes in it, placed within 1 cm (apples) and
1.5 cm (soles and boxes), with ids that hold from frame to frame."""

from __future__ import annotations

import time

import numpy as np
import pytest

from proto import DepthImage, Header, Image, topics
from services.perception.evaluate import visible_min_px
from tests.fixtures.collect import Collector
from tests.fixtures.perception_scenes import scenes
from tests.unit.perception.held_out import TOLERANCE_M
from twin.render import render_error

PERCEPTION = {"name": "perception", "module": "services.perception", "restart": {"policy": "never"},
              "inputs": {"rgb": "*/rgb", "depth": "*/depth", "camera_info": "*/camera_info"},
              "config": {"detector": "learned"}}  # fmt: skip


@pytest.mark.skipif(render_error() is not None, reason=f"no renderer: {render_error()}")
def test_the_learned_detector_publishes_every_class_with_stable_ids(cell_file, supervise, cell_bus, wait_until):
    s = scenes("heldout", 12)
    names = [c.name for c in s.classes]

    def in_view(k: int) -> np.ndarray:
        """Scene ``k``'s objects all in view: apples by 9 px, soles and boxes by their class's share."""
        o = s.objects_of(k)
        need = np.array([max(9 if names[c] == "apple" else 0, visible_min_px(names[c])) for c in s.object_class[o]])
        return o[s.object_pixels[o] >= need]

    # The scene with every class in view and the most objects.
    i = max(range(len(s)), key=lambda k: (len(set(s.object_class[in_view(k)])), len(in_view(k))))
    truth = [(names[s.object_class[j]], s.object_centre_m[j]) for j in in_view(i)]
    assert {name for name, _ in truth} == set(names)
    cf = cell_file([PERCEPTION])
    supervise(cf)
    bus = cell_bus(cf.cell, cf.endpoint, service="feeder")
    found = Collector()
    bus.subscribe_stream(topics.OBJECTS, service="perception", callback=found)
    assert wait_until(lambda: topics.alive_key(cf.cell, "perception") in bus.alive(topics.alive_pattern(cf.cell)), 60.0)
    info = s.info(i)
    pubs = {name: bus.publisher(stream, info.camera_id)
            for name, stream in (("info", topics.CAMERA_INFO), ("rgb", topics.RGB), ("depth", topics.DEPTH))}  # fmt: skip

    def send(stamp_ns: int) -> None:
        pubs["info"].publish(info)
        pubs["rgb"].publish(Image.from_array(s.rgb[i], header=Header(capture_time_ns=stamp_ns), camera_id=info.camera_id))
        pubs["depth"].publish(DepthImage.from_array(s.depth_mm[i], header=Header(capture_time_ns=stamp_ns), camera_id=info.camera_id))

    assert wait_until(lambda: send(time.time_ns()) or len(found), 30.0, 0.2)  # until the service hears us
    n = len(found)
    send(time.time_ns())
    assert wait_until(lambda: len(found) > n, 10.0)
    first, last = found.snapshot()[0], found.snapshot()[-1]
    assert last.detector == "learned" and last.header.frame_id == "world" and len(truth) >= 5
    for name, centre in truth:  # every object in view has a detection of its class near it
        near = [np.linalg.norm(np.asarray(o.centroid_m) - centre) for o in last.objects if o.class_name == name]
        assert min(near, default=np.inf) < TOLERANCE_M[name], (name, near)
    ids = {o.object_id for o in last.objects}
    assert len(ids) == len(last.objects) and min(ids) >= 0
    assert ids == {o.object_id for o in first.objects}  # the same objects, the same ids
