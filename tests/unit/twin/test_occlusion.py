"""Occlusion of the worker's joints: rays from the camera through the physics geometry."""

from __future__ import annotations

import numpy as np
import sapien

from services.twin.config import Config
from services.twin.core import TwinCore
from twin.occlusion import occluded_joints
from twin.scenes.build import add_box, new_scene
from twin.worker import Capsule
from twin.worker_body import WorkerBody

EYE = (0.0, 1.0, 2.0)


def _capsule(link, a, b, r):
    return Capsule(link, np.array(a, float), np.array(b, float), r)


def _scene_with(capsules):
    scene = new_scene(render=False)
    WorkerBody(scene, capsules, render=False)
    scene.step()  # kinematic bodies take their poses
    return scene


CHEST = _capsule("chest", (0, -0.5, 1.2), (0, -0.5, 1.5), 0.15)
FOREARM = _capsule("forearm", (-0.2, -0.2, 1.4), (0.2, -0.2, 1.4), 0.04)


def test_a_joint_inside_its_own_capsule_is_seen():
    scene = _scene_with([CHEST])
    joints = np.array([[0, -0.5, 1.35], [0, -0.5, 1.2]])
    assert not occluded_joints(scene.physx_system, EYE, joints, [CHEST]).any()


def test_a_box_between_the_camera_and_a_joint_hides_only_that_joint():
    scene = _scene_with([CHEST])
    joints = np.array([[0, -0.5, 1.35], [0.6, -0.5, 1.0]])
    eye, far = np.array(EYE), joints[1]
    mid = eye + 0.5 * (far - eye)
    add_box(scene, "obstacle", (0.05, 0.05, 0.05), sapien.Pose(mid), color=(1, 1, 1, 1), render=False)
    hidden = occluded_joints(scene.physx_system, EYE, joints, [CHEST])
    assert hidden.tolist() == [False, True]


def test_another_part_of_the_worker_hides_a_joint_behind_it_only_when_it_covers_it():
    hand = _capsule("hand", (-0.03, -0.3, 1.4), (0.03, -0.3, 1.4), 0.04)  # in front of the chest
    capsules = [CHEST, FOREARM, hand]
    scene = _scene_with(capsules)
    eye = (0.0, 1.0, 1.4)  # straight in front, the forearm across the line of sight
    # The chest joint: the forearm (8 cm thick) crosses a chest 30 cm across, which stays in view. The
    # hand's joint: the forearm covers that hand (8 cm across) from the camera. A point on the forearm.
    joints = np.array([[0, -0.5, 1.35], [0.0, -0.3, 1.4], [0.0, -0.2, 1.4]])
    hidden = occluded_joints(scene.physx_system, eye, joints, capsules)
    assert hidden.tolist() == [False, True, False]
    # A thin bar (2 cm) across the hand, like a gripper finger, leaves it in view.
    scene = _scene_with([CHEST, hand])
    add_box(scene, "finger", (0.2, 0.01, 0.01), sapien.Pose([0.0, -0.2, 1.4]), color=(1, 1, 1, 1), render=False)
    assert _blocked_centre(scene, eye, joints[1], [CHEST, hand])  # the finger is on the line of sight
    assert not occluded_joints(scene.physx_system, eye, joints[1:2], [CHEST, hand]).any()


def test_in_the_default_cell_the_bench_hides_the_legs_and_the_head_is_seen():
    core = TwinCore(Config(render=False))
    for _ in range(24):
        core.step()
    state = core.worker_state
    hidden = occluded_joints(core.scene.physx_system, core.config.camera.eye_m, state.joints, state.capsules)
    assert hidden[state_index("knee_left")] and hidden[state_index("ankle_right")]
    assert not hidden[state_index("head")] and not hidden[state_index("neck")]


def test_the_skeleton_stream_reports_hidden_joints_as_inferred():
    core = TwinCore(Config(render=False))
    skeletons = []
    for _ in range(240):
        for out in core.step():
            if out.stream.name == "skeleton":
                skeletons.append(out.msg)
    assert len(skeletons) >= 25
    by_name = [{j.name: j for j in s.joints} for s in skeletons]
    assert all(not j["knee_left"].tracked and j["knee_left"].confidence < 1.0 for j in by_name)
    assert sum(j["head"].tracked for j in by_name) >= len(by_name) - 2  # dropouts are rare


def _blocked_centre(scene, eye, joint, capsules) -> bool:
    from twin.occlusion import _rays_blocked, holders

    own = holders(np.asarray(joint, float).reshape(1, 3), capsules)
    [blocked] = _rays_blocked(scene.physx_system, np.asarray(eye, float), np.asarray(joint, float), own, "worker/", 0.02)
    return blocked


def state_index(name: str) -> int:
    from proto.sensors import BODY_JOINTS

    return BODY_JOINTS.index(name)
