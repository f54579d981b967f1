"""The twin service over the bus: it publishes what a real cell's sensors and robot would, and obeys commands."""

from __future__ import annotations

import numpy as np

import proto
from proto import topics
from twin.render import render_error


def test_the_twin_publishes_the_cell_and_follows_a_joint_command(cell_file, supervise, cell_bus, wait_until):
    cf = cell_file([{
        "name": "twin", "module": "services.twin",
        "restart": {"policy": "never"},
        "inputs": {"joint_command": "*/joint_command"},
        "config": {"robot": "yumi", "camera": {"width_px": 160, "height_px": 120, "rate_hz": 5.0}},
    }])  # fmt: skip
    run = supervise(cf)
    bus = cell_bus(cf.cell, cf.endpoint)
    joints = bus.subscribe_stream(topics.JOINT_STATE, service="twin", instance="left")
    skeletons = bus.subscribe_stream(topics.SKELETON, service="twin")
    hands = bus.subscribe_stream(topics.HAND_KEYPOINTS, service="twin")
    clock = bus.subscribe_stream(topics.CLOCK, service="twin")
    images = bus.subscribe_stream(topics.RGB, service="twin")
    assert wait_until(lambda: bus.alive(topics.alive_pattern(cf.cell)), 60.0), "the twin never came up"

    state = joints.recv(timeout_s=30.0)
    assert state is not None and state.arm == "left" and len(state.position_rad) == 7
    skeleton = skeletons.recv(timeout_s=10.0)
    assert skeleton is not None and len(skeleton.joints) == len(proto.sensors.BODY_JOINTS)
    assert {j.name for j in skeleton.joints} == set(proto.sensors.BODY_JOINTS)
    head = skeleton.joint("head").xyz_m
    neck = skeleton.joint("neck").xyz_m
    shoulders = [skeleton.joint(f"shoulder_{s}").xyz_m for s in ("left", "right")]
    # A standing adult, z up, metres: the head above the neck, the neck above the shoulders, which are
    # a shoulder width apart (not, say, a body lying down or in centimetres).
    assert 1.3 < head[2] < 2.1 and head[2] > neck[2] > max(s[2] for s in shoulders) - 0.05
    assert 0.25 < float(np.linalg.norm(np.subtract(shoulders[0], shoulders[1]))) < 0.55
    kp = hands.recv(timeout_s=10.0)
    assert kp is not None and len(kp.keypoints) == 21
    tick = clock.recv(timeout_s=10.0)
    assert tick is not None and tick.sim_time_ns > 0 and tick.header.sim_step == tick.step

    # Command the left arm a little away from where it is and watch it get there.
    target = np.array(state.position_rad) + np.array([0.2, -0.1, 0.1, 0.1, 0.1, 0.1, 0.2])
    cmd = bus.publisher(topics.JOINT_COMMAND, "left")

    def reached() -> bool:
        cmd.publish(proto.JointCommand(header=proto.Header(), arm="left", position_rad=list(target)))
        latest = joints.recv(timeout_s=1.0)
        return latest is not None and np.abs(np.array(latest.position_rad) - target).max() < 0.01

    assert wait_until(reached, 30.0), "the arm did not reach the commanded joint positions"
    if render_error() is None:
        image = images.recv(timeout_s=20.0)
        assert image is not None and image.width_px == 160 and image.array().shape == (120, 160, 3)
    run.stop.set()
    run.thread.join(30)
    assert run.code == 0
