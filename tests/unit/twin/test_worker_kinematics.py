"""The simulated worker moves like a person: trunk, elbows and head change continuously and no faster than a
body can (the safety service's separation distance and the intent model's inputs both follow from it)."""

from __future__ import annotations

import numpy as np
import pytest

from twin.worker import LayoutView, Worker, motion, population
from twin.worker.body import JOINT_INDEX, SIDES

TABLE_M = 0.75
STAND = (0.0, -0.52, 0.0)
BUFFER = (0.15, -0.27, TABLE_M)
BUTTON = (-0.40, -0.25, TABLE_M + 0.03)
DT = 1.0 / 30.0


def bench_apples(rng: np.random.Generator, n: int = 10) -> dict[str, tuple[float, float, float]]:
    """Apples scattered over the bench's near 0.6 x 0.4 m, some at the edge of reach."""
    return {f"apple_{k}": (float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-0.25, 0.15)), TABLE_M + 0.04)
            for k in range(n)}


def picking_joints(participant, seed: int, t_s: float) -> tuple[np.ndarray, list[float]]:
    """The true joint positions, (frames, 25, 3), of a worker picking for ``t_s`` seconds (the bench
    refilled when empty), and the reach error at each grasp."""
    rng = np.random.default_rng(seed)
    view = LayoutView(stand_position=STAND, buffer_position=BUFFER, reset_button_position=BUTTON,
                      apples=bench_apples(rng), table_height_m=TABLE_M)
    worker = Worker(participant, view, seed)
    joints, grasp_errors = [], []
    while worker.t < t_s:
        st = worker.step(DT)
        for e in st.events:
            if e.kind == "grasped":
                view.apples.pop(e.object_id)
                grasp_errors.append(max(st.reach_error_m.values()))
        if not view.apples:
            view.apples = bench_apples(rng)
        joints.append(st.joints)
    return np.array(joints), grasp_errors


@pytest.fixture(scope="module")
def picking():
    """Four participants, 40 s of picking each: speeds of every joint between frames (m/s)."""
    speeds, errors = [], []
    for i, p in enumerate(population(4, 2024)):
        joints, grasp_errors = picking_joints(p, i, 40.0)
        speeds.append(np.linalg.norm(np.diff(joints[15:], axis=0), axis=2) / DT)
        errors += grasp_errors
    return np.concatenate(speeds), errors


def test_trunk_moves_no_faster_than_a_persons(picking):
    speeds, _ = picking
    # The trunk leans at most behaviour.TRUNK_LEAN_RATE_RAD_S about the pelvis (~0.5 m below the shoulders) and
    # twists a little: the top of the spine and the shoulders stay under ~1 m/s, most of the time far under.
    for joint in ("spine_shoulder", "shoulder_left", "shoulder_right", "neck"):
        v = speeds[:, JOINT_INDEX[joint]]
        assert v.max() < 1.0, joint
        assert np.percentile(v, 90) < 0.7, joint
    # It does lean: the shoulders travel, and not only with the arms.
    assert np.percentile(speeds[:, JOINT_INDEX["spine_shoulder"]], 90) > 0.1


def test_elbows_and_head_never_jump(picking):
    speeds, _ = picking
    wrist = max(speeds[:, JOINT_INDEX[f"wrist_{s}"]].max() for s in SIDES)
    for joint in ("elbow_left", "elbow_right", "head"):
        v = speeds[:, JOINT_INDEX[joint]]
        assert v.max() < max(2.0 * wrist, 2.5), joint  # a flip of the elbow's side moved it 0.5 m in a frame
        assert np.percentile(v, 99) < 1.6, joint


def test_the_hand_still_gets_where_it_is_sent(picking):
    _, errors = picking
    assert len(errors) > 40
    assert max(errors) < 0.005  # the trunk's lag never leaves a grasp short


def test_critically_damped_follows_a_step_smoothly_within_its_rate_limit():
    f = motion.CriticallyDamped([0.0, 0.0], 7.0, (1.0, 10.0))
    xs = np.array([f.step([0.6, 0.6], 0.01) for _ in range(300)])
    steps = np.diff(np.vstack([[0.0, 0.0], xs]), axis=0) / 0.01
    assert np.all(steps[:, 0] <= 1.0 + 1e-9) and np.all(steps >= -1e-12)  # never faster, never back
    assert np.all(xs <= 0.6 + 1e-9)  # no overshoot
    assert xs[-1] == pytest.approx([0.6, 0.6], abs=1e-4)
    # The unlimited axis: 90 % of the step after ~3.9 / omega, and it starts from rest (no jump in speed).
    t90 = 0.01 * (np.argmax(xs[:, 1] >= 0.54) + 1)
    assert 0.5 < t90 < 0.62
    assert steps[0, 1] < 0.15 * steps[:, 1].max()  # a first-order lag would start at its fastest
    # The limited axis takes the time its rate allows.
    assert 0.01 * (np.argmax(xs[:, 0] >= 0.54) + 1) >= 0.54
    # Exact stepping: one big step lands where many small ones do, no blow-up at any dt.
    a, b = motion.CriticallyDamped(0.0, 7.0, 100.0), motion.CriticallyDamped(0.0, 7.0, 100.0)
    big = a.step(1.0, 0.5)
    for _ in range(500):
        small = b.step(1.0, 0.001)
    assert big == pytest.approx(small, abs=1e-9)
    assert motion.CriticallyDamped(0.0, 7.0, 100.0).step(1.0, 10.0) == pytest.approx(1.0)


def test_elbow_moves_continuously_as_the_arm_crosses_the_plane_of_down_and_outward():
    # The elbow once took the side of n x u that faced outward: crossing the plane of down and outward
    # (the arm down and across the body, or out to the side) flipped it round the arm in one step.
    l1, l2 = 0.30, 0.27
    shoulder = np.array([0.2, 0.0, 1.4])
    down = np.array([0.0, -0.51, -0.86])  # down and back, as the body uses it
    out = np.array([1.0, 0.0, 0.0])
    across = np.cross(down, out) / np.linalg.norm(np.cross(down, out))
    for angle in (-1.2, -0.8, 2.0, 2.5):  # directions in that plane, away from the reference itself
        c = np.cos(angle) * down + np.sin(angle) * out
        path = [shoulder + 0.45 * (np.cos(b) * c + np.sin(b) * across) for b in np.linspace(-0.5, 0.5, 201)]
        elbows = [motion.two_link_ik(shoulder, w, l1, l2, swivel_rad=0.4, outward=out, down=down).elbow
                  for w in path]
        wrist_step = np.linalg.norm(np.diff(path, axis=0), axis=1).max()
        assert np.linalg.norm(np.diff(elbows, axis=0), axis=1).max() < 1.5 * wrist_step, angle


def test_previous_elbow_direction_limits_the_swivels_turn():
    l1, l2 = 0.30, 0.27
    shoulder = np.zeros(3)
    target = np.array([0.0, 0.4, -0.2])
    free = motion.two_link_ik(shoulder, target, l1, l2, swivel_rad=0.0, outward=[1, 0, 0])
    turned = motion.two_link_ik(shoulder, target, l1, l2, swivel_rad=1.2, outward=[1, 0, 0])
    limited = motion.two_link_ik(shoulder, target, l1, l2, swivel_rad=1.2, outward=[1, 0, 0],
                                 previous=free.elbow_dir, max_turn_rad=0.2)
    angle = np.arccos(np.clip(np.dot(free.elbow_dir, limited.elbow_dir), -1, 1))
    assert angle == pytest.approx(0.2, abs=1e-6)
    assert np.dot(limited.elbow_dir, turned.elbow_dir) > np.dot(free.elbow_dir, turned.elbow_dir)  # toward it
    assert np.linalg.norm(limited.elbow - shoulder) == pytest.approx(l1, abs=1e-9)
    assert np.linalg.norm(limited.wrist - target) < 1e-9


def test_head_turns_continuously_as_the_gaze_point_passes_behind_and_below():
    facing = np.array([0.0, 1.0, 0.0])
    heads = []
    for a in np.linspace(-np.pi, np.pi, 721):  # a gaze direction 1 rad below the horizon, all round
        g = np.array([np.cos(a) * np.cos(-1.0), np.sin(a) * np.cos(-1.0), np.sin(-1.0)])
        heads.append(motion.head_rotation(facing, g, yaw_share=0.7, pitch_share=0.6)[:, 1])
    assert np.linalg.norm(np.diff(heads, axis=0), axis=1).max() < 0.05
    # Straight ahead and below: the head pitches down, no yaw; a point to the right turns it right.
    ahead = motion.head_rotation(facing, [0.0, 0.5, -0.5], yaw_share=0.7, pitch_share=0.6)[:, 1]
    assert abs(ahead[0]) < 1e-9 and ahead[2] < -0.3
    right = motion.head_rotation(facing, [0.5, 0.5, 0.0], yaw_share=0.7, pitch_share=0.6)[:, 1]
    assert right[0] > 0.3
