"""The simulated worker: min-jerk motion, arm IK, body and hands, participants, task behaviour, tracking noise."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from proto.sensors import BODY_JOINTS, HAND_KEYPOINTS
from twin.worker import (
    LayoutView,
    Participant,
    TrackingNoise,
    TrackingNoiseParams,
    Worker,
    motion,
    population,
)
from twin.worker.body import (
    GRASP,
    KEYPOINT_INDEX,
    OPEN,
    PRESS,
    SIDES,
    BodyModel,
    hand_keypoints,
    hand_rotation,
)
from twin.worker.participant import FOREARM_RATIO, UPPER_ARM_RATIO

TABLE_M = 0.9
STAND = (0.0, -0.62, 0.0)
BUFFER = (0.40, -0.40, TABLE_M)
BUTTON = (-0.40, -0.42, TABLE_M)
DT = 1.0 / 30.0


def apple_grid() -> dict[str, tuple[float, float, float]]:
    """Ten apples on the near half of the bench, in reach of an ordinary standing worker."""
    xs = (-0.28, -0.14, 0.0, 0.14, 0.28)
    ys = (-0.30, -0.17)
    return {f"apple_{i}": (x, y, TABLE_M + 0.04) for i, (x, y) in enumerate((x, y) for y in ys for x in xs)}


def layout(apples=None, **kw) -> LayoutView:
    return LayoutView(stand_position=STAND, buffer_position=BUFFER, reset_button_position=BUTTON,
                      apples=dict(apple_grid() if apples is None else apples), table_height_m=TABLE_M, **kw)


def run_task(participant: Participant, seed: int = 0, *, apples=None, t_max_s: float = 60.0,
             full_at_s: float | None = None, until_done: bool = True, take_away=None):
    """Drive a worker the way the twin does: grasped apples leave the bench, released ones count into the
    buffer, a press clears the full flag. ``take_away(worker, state, view)`` may remove apples."""
    view = layout(apples)
    apples0 = view.current_apples()
    worker = Worker(participant, view, seed)
    buffer, events, states = [], [], []
    n = len(view.apples)
    while worker.t < t_max_s:
        if full_at_s is not None and worker.t >= full_at_s and not any(e.kind == "pressed_reset" for e in events):
            view.robot_buffers_full = True
        st = worker.step(DT)
        states.append(st)
        for e in st.events:
            events.append(e)
            if e.kind == "grasped":
                view.apples.pop(e.object_id)
            elif e.kind == "released":
                buffer.append(e.object_id)
            elif e.kind == "pressed_reset":
                view.robot_buffers_full = False
        if take_away is not None:
            take_away(worker, st, view)
        idle = st.hand_actions == {"left": "idle", "right": "idle"}
        if until_done and len(buffer) == n and full_at_s is None and idle:
            break
    return worker, buffer, events, states, apples0


# --- motion ---------------------------------------------------------------------------------------------

def test_reach_ends_at_target_with_a_min_jerk_bell_profile():
    p0, p1 = np.array([0.1, -0.4, 1.0]), np.array([-0.2, -0.1, 0.95])
    d = float(np.linalg.norm(p1 - p0))
    seg = motion.reach(p0, p1, peak_speed_m_s=1.2)
    T = seg.duration_s
    assert T == pytest.approx(1.875 * d / 1.2)
    ts = np.linspace(0.0, T, 2001)
    pos = np.array([seg.state(t)[0] for t in ts])
    speed = np.array([np.linalg.norm(seg.state(t)[1]) for t in ts])
    assert np.linalg.norm(pos[-1] - p1) < 0.02 and np.linalg.norm(pos[-1] - p1) < 1e-9
    assert np.linalg.norm(seg.state(T + 1.0)[0] - p1) < 1e-9  # holds at the target
    assert speed[0] < 1e-9 and speed[-1] < 1e-9
    k = int(np.argmax(speed))
    assert ts[k] == pytest.approx(T / 2, abs=T / 1000)  # single peak, in the middle
    assert np.all(np.diff(speed[: k + 1]) >= -1e-12) and np.all(np.diff(speed[k:]) <= 1e-12)
    np.testing.assert_allclose(speed, speed[::-1], atol=1e-9)  # symmetric
    assert speed.max() == pytest.approx(1.875 * d / T, rel=1e-6) and speed.max() == pytest.approx(1.2, rel=1e-6)
    # Straight path (no arc), velocity consistent with the position.
    direction = (p1 - p0) / d
    off_line = pos - p0 - np.outer((pos - p0) @ direction, direction)
    assert np.abs(off_line).max() < 1e-9
    num_v = np.gradient(pos, ts, axis=0)
    np.testing.assert_allclose(num_v[5:-5], np.array([seg.state(t)[1] for t in ts])[5:-5], atol=1e-4)


def test_short_reaches_take_at_least_the_minimum_duration():
    seg = motion.reach([0, 0, 1], [0.01, 0, 1], 1.2, min_duration_s=0.3)
    assert seg.duration_s == pytest.approx(0.3)


def test_replan_from_a_moving_state_is_continuous_and_ends_at_rest():
    first = motion.reach([0.0, -0.4, 1.0], [0.3, -0.1, 0.95], 1.2)
    t_switch = 0.45 * first.duration_s
    p, v, a = first.state(t_switch)
    goal = np.array([-0.2, -0.15, 0.95])
    second = motion.replan(p, v, a, goal, 1.2)
    p2, v2, a2 = second.state(0.0)
    np.testing.assert_allclose(p2, p, atol=1e-12)
    np.testing.assert_allclose(v2, v, atol=1e-12)
    np.testing.assert_allclose(a2, a, atol=1e-9)
    pe, ve, ae = second.state(second.duration_s)
    np.testing.assert_allclose(pe, goal, atol=1e-9)
    assert np.linalg.norm(ve) < 1e-9 and np.linalg.norm(ae) < 1e-9
    stopped = motion.stop(p, v, a, 0.25)
    assert np.linalg.norm(stopped.state(0.25)[1]) < 1e-9


# --- IK -------------------------------------------------------------------------------------------------

def test_ik_places_the_wrist_within_1_mm_and_keeps_segment_lengths():
    rng = np.random.default_rng(3)
    l1, l2 = 0.33, 0.26
    shoulder = np.array([0.2, -0.6, 1.4])
    for _ in range(300):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        target = shoulder + direction * rng.uniform(abs(l1 - l2) + 0.01, l1 + l2 - 0.001)
        ik = motion.two_link_ik(shoulder, target, l1, l2, swivel_rad=rng.uniform(0, 0.8), outward=[1, 0, 0])
        assert ik.reached
        assert np.linalg.norm(ik.wrist - target) < 1e-3
        assert np.linalg.norm(ik.elbow - shoulder) == pytest.approx(l1, abs=1e-9)
        assert np.linalg.norm(ik.wrist - ik.elbow) == pytest.approx(l2, abs=1e-9)
    # Reaching forward, swivel 0: the elbow hangs below the shoulder-wrist line; a swivel moves it out.
    target = shoulder + np.array([0.0, 0.45, -0.1])
    down = motion.two_link_ik(shoulder, target, l1, l2, swivel_rad=0.0, outward=[1, 0, 0])
    mid = (shoulder + target) / 2
    assert down.elbow[2] < mid[2] and abs(down.elbow[0] - shoulder[0]) < 1e-9
    out = motion.two_link_ik(shoulder, target, l1, l2, swivel_rad=0.4, outward=[1, 0, 0])
    assert out.elbow[0] > shoulder[0] and out.elbow[2] < mid[2]
    # Out of reach: clamped to the straight arm along the line, flagged.
    far = motion.two_link_ik(shoulder, shoulder + np.array([0.0, 1.0, 0.0]), l1, l2, swivel_rad=0.3, outward=[1, 0, 0])
    assert not far.reached
    assert np.linalg.norm(far.wrist - shoulder) == pytest.approx(l1 + l2, abs=1e-6)
    assert np.linalg.norm(far.elbow - shoulder) == pytest.approx(l1, abs=1e-9)


def test_body_arms_keep_the_participants_segment_lengths():
    p = Participant(seed=1, body_height_m=1.70)
    assert p.upper_arm_m == pytest.approx(UPPER_ARM_RATIO * 1.70) and p.forearm_m == pytest.approx(FOREARM_RATIO * 1.70)
    _, _, _, states, _ = run_task(p, 0, t_max_s=6.0, until_done=False)
    for st in states[::10]:
        for side in SIDES:
            s, e, w = (st.joint(f"{j}_{side}") for j in ("shoulder", "elbow", "wrist"))
            assert np.linalg.norm(e - s) == pytest.approx(p.upper_arm_m, abs=1e-9)
            assert np.linalg.norm(w - e) == pytest.approx(p.forearm_m, abs=1e-9)


# --- body and hands -------------------------------------------------------------------------------------

def test_hand_keypoints_are_21_near_the_wrist_and_shaped_by_the_action():
    p = Participant(seed=0)
    wrist = np.array([0.1, -0.3, 1.0])
    rot = hand_rotation([0, 1, 0], 0.4)
    tips = [KEYPOINT_INDEX[f"{f}_tip"] for f in ("index", "middle", "ring", "pinky")]
    palm = lambda kp: 0.5 * (kp[0] + kp[KEYPOINT_INDEX["middle_mcp"]])
    shapes = {}
    for name, shape in (("open", OPEN), ("grasp", GRASP), ("press", PRESS)):
        for side in SIDES:
            kp = hand_keypoints(wrist, rot, shape, side, p.hand_m)
            assert kp.shape == (len(HAND_KEYPOINTS), 3) == (21, 3)
            np.testing.assert_allclose(kp[0], wrist)
            assert np.linalg.norm(kp - wrist, axis=1).max() <= p.hand_m * 1.01
            assert np.linalg.norm(kp[1:] - wrist, axis=1).min() > 0.01
        shapes[name] = hand_keypoints(wrist, rot, shape, "right", p.hand_m)
    open_d = np.linalg.norm(shapes["open"][tips] - palm(shapes["open"]), axis=1)
    closed_d = np.linalg.norm(shapes["grasp"][tips] - palm(shapes["grasp"]), axis=1)
    assert np.all(closed_d < open_d - 0.01)
    press = shapes["press"]  # index straight, the other fingers curled
    assert np.linalg.norm(press[KEYPOINT_INDEX["index_tip"]] - wrist) > 0.85 * np.linalg.norm(
        shapes["open"][KEYPOINT_INDEX["index_tip"]] - wrist)
    for f in ("middle", "ring", "pinky"):
        assert np.linalg.norm(press[KEYPOINT_INDEX[f"{f}_tip"]] - palm(press)) < 0.7 * np.linalg.norm(
            shapes["open"][KEYPOINT_INDEX[f"{f}_tip"]] - palm(shapes["open"]))
    # Thumbs on the inside of each hand (palm down, fingers forward: the right thumb toward -x).
    left = hand_keypoints(wrist, rot, OPEN, "left", p.hand_m)
    assert shapes["open"][KEYPOINT_INDEX["thumb_tip"], 0] < wrist[0] < left[KEYPOINT_INDEX["thumb_tip"], 0]


def test_worker_state_has_all_joints_hands_and_capsules():
    p = Participant(seed=5)
    worker = Worker(p, layout(), seed=0)
    st = worker.step(DT)
    assert st.joints.shape == (len(BODY_JOINTS), 3) == (25, 3)
    assert set(st.hand_keypoints) == {"left", "right"}
    for side in SIDES:
        kp = st.hand_keypoints[side]
        assert kp.shape == (21, 3)
        np.testing.assert_allclose(kp[0], st.joint(f"wrist_{side}"))
        np.testing.assert_allclose(st.joint(f"hand_tip_{side}"), kp[KEYPOINT_INDEX["middle_tip"]])
        np.testing.assert_allclose(st.joint(f"thumb_{side}"), kp[KEYPOINT_INDEX["thumb_tip"]])
    # Standing upright at rest: head on top, feet on the floor, shoulders at about 0.818 H.
    assert st.joint("head")[2] > st.joint("neck")[2] > st.joint("spine_shoulder")[2] > st.joint("spine_base")[2]
    assert st.joint("foot_left")[2] < 0.05 and st.joint("foot_right")[2] < 0.05
    assert st.joint("shoulder_left")[2] == pytest.approx(p.shoulder_height_m, abs=0.02)
    assert st.joint("shoulder_right")[0] > st.joint("shoulder_left")[0]  # facing +y: right is +x
    links = {c.link for c in st.capsules}
    assert links == {"head", "torso", "upper_arm_left", "upper_arm_right", "forearm_left", "forearm_right",
                     "hand_left", "hand_right"}
    caps = {c.link: c for c in st.capsules}
    for c in st.capsules:
        assert c.a.shape == c.b.shape == (3,) and 0.02 < c.radius_m < 0.2
    np.testing.assert_allclose(caps["upper_arm_right"].a, st.joint("shoulder_right"))
    np.testing.assert_allclose(caps["forearm_right"].b, st.joint("wrist_right"))


def test_trunk_leans_toward_far_targets_only():
    p = Participant(seed=0)
    body = BodyModel(p)
    rot = {s: hand_rotation([0, 1, 0], 0.4) for s in SIDES}
    shapes = {s: OPEN for s in SIDES}
    near = {"left": np.array([-0.15, -0.35, 1.05]), "right": np.array([0.15, -0.35, 1.05])}
    far = dict(near, right=np.array([0.2, -0.05, 0.98]))
    a = body.pose(STAND, (0, 1, 0), near, rot, shapes)
    b = body.pose(STAND, (0, 1, 0), far, rot, shapes)
    assert a.trunk_lean_rad < 0.05
    assert 0.05 < b.trunk_lean_rad <= p.max_trunk_lean_rad
    assert b.joint("spine_shoulder")[1] > a.joint("spine_shoulder")[1] + 0.03  # leaned forward
    assert b.reached["right"]


# --- participants ---------------------------------------------------------------------------------------

def test_population_is_deterministic_distinct_and_prefix_stable():
    a, b = population(8, 42), population(8, 42)
    assert a == b
    assert population(3, 42) == a[:3]
    assert len({p.seed for p in a}) == 8 and len({p.body_height_m for p in a}) == 8
    other = population(8, 43)
    assert not {p.seed for p in a} & {p.seed for p in other}
    assert Participant.sample(a[2].seed) == a[2]


def test_sampled_participants_are_realistic():
    people = population(300, 7)
    for p in people:
        assert 0.8 <= p.peak_hand_speed_m_s <= 1.6 and 0.2 <= p.reaction_time_s <= 0.4
        assert sum(p.target_policy_weights) == pytest.approx(1.0)
        for ratio, value in ((UPPER_ARM_RATIO, p.upper_arm_m), (FOREARM_RATIO, p.forearm_m)):
            assert abs(value / (ratio * p.body_height_m) - 1.0) <= 0.071
        assert p.pace_mean_s > 0 and 0 <= p.hesitation_prob <= 0.35 and 0 <= p.change_of_mind_prob <= 0.25
    left = sum(p.preferred_hand == "left" for p in people) / len(people)
    assert 0.03 < left < 0.2
    heights = np.array([p.body_height_m for p in people])
    # Half women (~1.63 m), half men (~1.77 m): the mixture's mean and spread; the clip at 1.50 and
    # 1.98 m shapes only the tails.
    assert 1.68 < heights.mean() < 1.73 and 0.08 < heights.std() < 0.11
    assert heights.min() >= 1.5 and heights.max() <= 1.98 and np.mean((heights == 1.5) | (heights == 1.98)) < 0.03
    with pytest.raises(ValueError):
        Participant(seed=0, target_policy_weights=(0.5, 0.2, 0.2))


# --- behaviour ------------------------------------------------------------------------------------------

def test_worker_picks_every_apple_into_its_buffer_in_plausible_time():
    p = population(4, 11)[1]
    worker, buffer, events, states, apples0 = run_task(p, seed=3)
    assert all(worker.can_reach("left", c) or worker.can_reach("right", c) for c in apples0.values())
    assert sorted(buffer) == sorted(apples0)
    assert 8.0 < worker.t < 60.0  # ten apples: about 1-6 s each
    grasped = [e for e in events if e.kind == "grasped"]
    released = [e for e in events if e.kind == "released"]
    assert len(grasped) == len(released) == len(apples0)
    for g in grasped:  # the hand closes on the apple: its grasp point within 2 cm of the apple's centre
        assert np.linalg.norm(np.array(g.position) - apples0[g.object_id]) < 0.02
    for r in released:  # over the buffer
        assert np.linalg.norm(np.array(r.position)[:2] - np.array(BUFFER[:2])) < 0.06
        assert TABLE_M < r.position[2] < TABLE_M + 0.2
    # Each apple: reached for (or switched to), grasped, then released, in that order.
    for apple in apples0:
        kinds = [e.kind for e in events if e.object_id == apple and e.kind != "hesitated"]
        i = kinds.index("grasped")
        assert kinds[i + 1:] == ["released"] and kinds[i - 1] in ("reach_started", "target_changed")
    # While held, the apple moves with the hand; the motion never jumps.
    wrists = np.array([[st.joint(f"wrist_{s}") for s in SIDES] for st in states])
    step = np.linalg.norm(np.diff(wrists, axis=0), axis=2).max()
    assert step < 1.6 * 1.25 * 1.2 * DT
    assert max(max(st.reach_error_m.values()) for st in states) < 0.03  # the arm gets where it is sent


def test_held_apple_rides_in_the_hand():
    p = population(4, 11)[0]
    _, _, _, states, _ = run_task(p, seed=0, t_max_s=8.0, until_done=False)
    held_states = [st for st in states if st.held]
    assert held_states
    for st in held_states:
        for side, (_, centre) in st.held.items():
            kp = st.hand_keypoints[side]
            assert np.linalg.norm(centre - kp[0]) < p.hand_m  # in the hand, not left behind
            assert np.linalg.norm(kp[[4, 8, 12, 16, 20]] - centre, axis=1).min() < 0.06


def test_worker_presses_reset_when_the_robot_buffers_are_full():
    p = population(4, 11)[2]
    _, _, events, states, _ = run_task(p, seed=1, full_at_s=4.0, t_max_s=12.0, until_done=False)
    presses = [e for e in events if e.kind == "pressed_reset"]
    assert len(presses) == 1
    assert 4.0 + p.reaction_time_s <= presses[0].t_s < 4.0 + 6.0
    st = next(s for s in states if s.t_s == presses[0].t_s)
    tip = st.hand_keypoints[presses[0].hand][KEYPOINT_INDEX["index_tip"]]
    assert np.linalg.norm(tip - np.array(BUTTON)) < 0.02
    assert "press" in {a for s in states for a in s.hand_actions.values()}
    # Not told: never presses.
    _, _, events2, _, _ = run_task(p, seed=1, t_max_s=8.0, until_done=False)
    assert not [e for e in events2 if e.kind == "pressed_reset"]


def test_same_participant_and_seed_move_identically_and_others_differently():
    p, q = population(2, 5)
    _, _, ev1, s1, _ = run_task(p, seed=4, t_max_s=6.0, until_done=False)
    _, _, ev2, s2, _ = run_task(p, seed=4, t_max_s=6.0, until_done=False)
    assert ev1 == ev2
    for a, b in zip(s1, s2, strict=True):
        np.testing.assert_array_equal(a.joints, b.joints)
        for side in SIDES:
            np.testing.assert_array_equal(a.hand_keypoints[side], b.hand_keypoints[side])
    _, _, _, s3, _ = run_task(q, seed=4, t_max_s=6.0, until_done=False)
    diff = max(np.abs(a.joints - b.joints).max() for a, b in zip(s1, s3))
    assert diff > 0.05


def test_hesitation_pauses_mid_reach_and_still_picks():
    p = Participant(seed=9, hesitation_prob=1.0, change_of_mind_prob=0.0, both_hands_prob=0.0)
    _, buffer, events, states, apples0 = run_task(p, seed=0, apples=dict(list(apple_grid().items())[:3]))
    assert sorted(buffer) == sorted(apples0)
    hes = [e for e in events if e.kind == "hesitated"]
    assert len(hes) == 3
    # After each hesitation the hand brakes to rest short of the apple, stays a while, then goes on.
    for e in hes:
        window = [st for st in states if st.t_s >= e.t_s]
        n = next(i for i, st in enumerate(window) if st.hand_actions[e.hand] != "hesitate")
        w = np.array([st.joint(f"wrist_{e.hand}") for st in window[: n + 1]])
        speed = np.linalg.norm(np.diff(w, axis=0), axis=1) / DT
        assert n * DT >= 0.3 and (speed < 0.02).sum() * DT >= 0.15
        grasp_at = next(st for st in window if st.hand_actions[e.hand] == "grasp")
        assert np.linalg.norm(w[n] - grasp_at.joint(f"wrist_{e.hand}")) > 0.005  # it stopped short


def test_change_of_mind_switches_target_mid_reach_smoothly():
    p = Participant(seed=9, hesitation_prob=0.0, change_of_mind_prob=1.0, both_hands_prob=0.0)
    _, buffer, events, states, apples0 = run_task(p, seed=0, apples=dict(list(apple_grid().items())[:4]))
    assert sorted(buffer) == sorted(apples0)
    changes = [e for e in events if e.kind == "target_changed"]
    assert len(changes) >= 2
    for c in changes:  # the switch happens while the hand moves: mid-flight, no jump
        before = next(st for st in reversed(states) if st.t_s < c.t_s)
        at = next(st for st in states if st.t_s == c.t_s)
        assert np.linalg.norm(at.joint(f"wrist_{c.hand}") - before.joint(f"wrist_{c.hand}")) / DT > 0.02
        assert c.detail.startswith("from ")
    wrists = np.array([[st.joint(f"wrist_{s}") for s in SIDES] for st in states])
    assert np.linalg.norm(np.diff(wrists, axis=0), axis=2).max() < 1.6 * 1.5 * 1.25 * DT


def test_a_target_taken_by_the_robot_makes_the_worker_retarget():
    p = Participant(seed=3, hesitation_prob=0.0, change_of_mind_prob=0.0, both_hands_prob=0.0)
    taken: list[str] = []

    def robot_takes(worker, st, view):
        if not taken and st.action == "reach" and st.target_id is not None:
            taken.append(st.target_id)
            view.apples.pop(st.target_id)

    _, buffer, events, _, apples0 = run_task(p, seed=0, apples=dict(list(apple_grid().items())[:3]),
                                             take_away=robot_takes)
    assert taken and taken[0] not in buffer
    assert sorted(buffer) == sorted(set(apples0) - set(taken))
    switch = [e for e in events if e.kind == "target_changed" and e.detail == f"from {taken[0]}"]
    assert switch
    t_taken = next(e.t_s for e in events if e.kind == "reach_started" and e.object_id == taken[0])
    assert switch[0].t_s - t_taken >= p.reaction_time_s


def test_a_touched_worker_draws_back_its_reaching_hand_after_its_reaction_time():
    p = Participant(seed=3, hesitation_prob=0.0, change_of_mind_prob=0.0, both_hands_prob=0.0)
    touch: dict[str, float] = {}

    def robot_touches(worker, st, view):
        side = st.active_hand
        if not touch and st.action == "reach" and side is not None:
            touch["t"], touch["side"], touch["apple"] = worker.t, side, st.target_id
            other = "left" if side == "right" else "right"
            worker.touched(f"upper_arm_{other}")  # the idle hand's side: nothing to give up
            worker.touched(f"hand_{side}")

    _, buffer, events, states, apples0 = run_task(p, seed=0, apples=dict(list(apple_grid().items())[:3]),
                                                  take_away=robot_touches)
    withdrew = [e for e in events if e.kind == "withdrew"]
    assert len(withdrew) == 1
    assert withdrew[0].hand == touch["side"] and withdrew[0].object_id == touch["apple"]
    assert p.reaction_time_s <= withdrew[0].t_s - touch["t"] <= p.reaction_time_s + 2 * DT
    # Up to the reaction the reach went on; from it the hand returns, holding nothing.
    during = [s for s in states if touch["t"] < s.t_s < withdrew[0].t_s]
    assert during and all(s.hand_actions[touch["side"]] == "reach" for s in during)
    after = next(s for s in states if s.t_s > withdrew[0].t_s)
    assert after.hand_actions[touch["side"]] == "return" and touch["side"] not in after.held
    # The worker goes on: it reaches again and every apple ends in its buffer, the one given up too.
    later = [e for e in events if e.kind == "reach_started" and e.t_s > withdrew[0].t_s]
    assert later and sorted(buffer) == sorted(apples0)


def test_a_touch_leaves_a_carried_apple_alone_and_the_head_draws_back_every_reaching_hand():
    p = Participant(seed=3, hesitation_prob=0.0, change_of_mind_prob=0.0, both_hands_prob=0.0)
    grid = apple_grid()
    # Touched on the hand that carries an apple: it carries on to the buffer.
    view = layout(apples={"apple_2": grid["apple_2"]})
    worker = Worker(p, view, seed=0)
    touched_at = None
    while worker.t < 6.0:
        st = worker.step(DT)
        for e in st.events:
            if e.kind == "grasped":
                view.apples.pop(e.object_id)
        if touched_at is None and st.held:
            touched_at = worker.t
            worker.touched(f"forearm_{next(iter(st.held))}")
        assert not [e for e in st.events if e.kind == "withdrew"]
        if touched_at is not None and any(e.kind == "released" for e in st.events):
            break
    else:
        raise AssertionError("the carried apple never reached the buffer")
    # Touched on the head while reaching: the reaching hand draws back all the same.
    view = layout(apples={"apple_2": grid["apple_2"]})
    worker = Worker(p, view, seed=0)
    kinds, touched = [], False
    while worker.t < 3.0:
        st = worker.step(DT)
        kinds += [e.kind for e in st.events]
        if st.action == "reach" and not touched:
            touched = True
            worker.touched("head")
    assert touched and "withdrew" in kinds


def test_the_worker_leaves_alone_an_apple_the_robot_is_over():
    p = Participant(seed=3, hesitation_prob=0.0, change_of_mind_prob=0.0, both_hands_prob=0.0)
    grid = apple_grid()
    first, second = "apple_2", "apple_7"  # two apples in the middle, one behind the other
    robot = np.array([[grid[first][0] + 0.05, grid[first][1], TABLE_M + 0.15]])  # a gripper above the first
    view = layout(apples={first: grid[first], "apple_0": grid["apple_0"]}, robot_points=lambda: robot)
    worker = Worker(p, view, seed=0)
    reached = []
    while worker.t < 3.0:
        reached += [e.object_id for e in worker.step(DT).events if e.kind == "reach_started"]
    assert reached and first not in reached  # the other apple, not the one under the robot
    # Nor past the robot: an apple whose straight line from the hand runs under the gripper.
    view = layout(apples={second: grid[second]}, robot_points=lambda: np.array([[grid[second][0], -0.24, TABLE_M + 0.1]]))
    worker = Worker(p, view, seed=0)
    while worker.t < 3.0:
        assert not [e for e in worker.step(DT).events if e.kind == "reach_started"]
    # The robot gone, the worker takes it.
    view.robot_points = None
    while worker.t < 6.0:
        reached += [e.object_id for e in worker.step(DT).events if e.kind == "reach_started"]
    assert second in reached
    assert 0.10 <= Participant.sample(5).robot_clearance_m <= 0.20


def test_the_worker_does_not_lean_its_head_into_the_robot():
    # A tall worker bends far over the bench for the far apple: with a robot link where its head would
    # go (though well clear of the apple and of the hand's way to it), it takes the near apple instead,
    # and the far one once the robot has gone.
    p = Participant(seed=3, body_height_m=1.85, preferred_hand="right", hesitation_prob=0.0, change_of_mind_prob=0.0,
                    both_hands_prob=0.0, target_policy_weights=(0.0, 0.0, 1.0))  # fmt: skip
    far, near = (0.08, -0.10, TABLE_M + 0.04), (0.30, -0.32, TABLE_M + 0.04)
    probe = Worker(p, layout(apples={}), seed=0)
    head_now = probe.state.joint("head")
    body = BodyModel(p)
    lean = body.trunk_goal(STAND, (0.0, 1.0, 0.0), {"right": probe._grasp_goal("right", np.array(far))[0],
                                                    "left": probe.state.joint("wrist_left")})  # fmt: skip
    head_then = body.head_centre(STAND, (0.0, 1.0, 0.0), lean)
    assert head_then[1] > head_now[1] + 0.3 and head_then[2] < head_now[2] - 0.1  # it leans far forward
    link = 0.5 * (head_now + head_then) + np.array([-0.26, 0.0, 0.05])  # beside the head's way there
    hand_start = probe.held_position("right")[:2]
    ab = np.array(far[:2]) - hand_start
    u = np.clip(np.dot(link[:2] - hand_start, ab) / np.dot(ab, ab), 0.0, 1.0)
    assert np.linalg.norm(link[:2] - (hand_start + u * ab)) > p.robot_clearance_m + 0.03  # clear of the hand's way
    view = layout(apples={"far": far, "near": near}, robot_points=lambda: link[None])
    worker = Worker(p, view, seed=0)
    reached = []
    while worker.t < 2.5:
        reached += [e.object_id for e in worker.step(DT).events if e.kind == "reach_started"]
    assert reached == ["near"]  # the sweep policy would take the far (left-most) one first
    view.apples.pop("near")
    view.robot_points = None
    while worker.t < 6.0:
        reached += [e.object_id for e in worker.step(DT).events if e.kind == "reach_started"]
    assert reached[:2] == ["near", "far"]
    # Without the link the same worker goes for the far apple first.
    worker = Worker(p, layout(apples={"far": far, "near": near}), seed=0)
    first = []
    while worker.t < 2.5 and not first:
        first = [e.object_id for e in worker.step(DT).events if e.kind == "reach_started"]
    assert first == ["far"]


def test_the_second_hand_of_a_two_handed_pick_leaves_alone_an_apple_the_robot_is_over():
    # Both hands go: the first for the left apple; the second would take the right one, but a gripper is
    # over it, so the second hand stays at rest.
    p = Participant(seed=3, preferred_hand="left", hesitation_prob=0.0, change_of_mind_prob=0.0,
                    both_hands_prob=1.0, target_policy_weights=(0.0, 0.0, 1.0))  # fmt: skip
    grid = apple_grid()
    left, right = grid["apple_0"], grid["apple_4"]
    gripper = np.array([right[0] - 0.05, right[1], TABLE_M + 0.15])

    def reaches(robot):
        view = layout(apples={"left": left, "right": right}, robot_points=lambda: robot)
        worker, hands = Worker(p, view, seed=0), []
        while worker.t < 2.0:
            hands += [(e.hand, e.object_id) for e in worker.step(DT).events if e.kind == "reach_started"]
        return hands

    assert reaches(np.zeros((0, 3))) == [("left", "left"), ("right", "right")]
    # With the gripper there the first hand's choice is the same (the left apple is clear of it).
    assert reaches(gripper[None]) == [("left", "left")]


def test_a_worker_waiting_for_the_robot_takes_its_hands_off_the_bench():
    # The only apple lies under the gripper: the worker waits, its hands at rest over the bench at first,
    # then off the bench in front of its hips (hands hovering beside a working arm hold it at the
    # separation monitor's stop); the robot gone, it reaches from there and picks the apple.
    p = Participant(seed=3, hesitation_prob=0.0, change_of_mind_prob=0.0, both_hands_prob=0.0)
    apple = apple_grid()["apple_2"]
    robot = np.array([[apple[0] + 0.05, apple[1], TABLE_M + 0.15]])
    view = layout(apples={"apple_2": apple}, robot_points=lambda: robot)
    worker = Worker(p, view, seed=0)
    rest = {s: worker.state.joint(f"wrist_{s}").copy() for s in SIDES}
    states = []
    while worker.t < 1.0:
        states.append(worker.step(DT))
    for s in SIDES:  # it waits at rest first
        assert np.linalg.norm(states[-1].joint(f"wrist_{s}") - rest[s]) < 0.01
    while worker.t < 4.0:
        states.append(worker.step(DT))
    assert not [e for st in states for e in st.events]
    gripper = robot[0]
    for s in SIDES:
        w = states[-1].joint(f"wrist_{s}")
        assert w[2] < rest[s][2] - 0.05 and w[1] < rest[s][1] - 0.02  # lower, and nearer the body
        assert w[1] < STAND[1] + 0.12  # short of the bench
        assert np.linalg.norm(w - gripper) > np.linalg.norm(rest[s] - gripper) + 0.05
        assert states[-1].reached[s]
    view.robot_points = None
    while worker.t < 7.0 and not any(e.kind == "grasped" for e in states[-1].events):
        states.append(worker.step(DT))
    assert [e.object_id for st in states for e in st.events if e.kind == "grasped"] == ["apple_2"]
    wrists = np.array([[st.joint(f"wrist_{s}") for s in SIDES] for st in states])
    assert np.linalg.norm(np.diff(wrists, axis=0), axis=2).max() < 0.06  # no jumps at 30 Hz
    # With no apple left at all it waits off the bench likewise.
    worker = Worker(p, layout(apples={}), seed=0)
    while worker.t < 4.0:
        st = worker.step(DT)
    assert all(st.joint(f"wrist_{s}")[2] < rest[s][2] - 0.05 for s in SIDES)


def test_unreachable_apples_are_left_alone():
    p = Participant(seed=0)
    apples = {"far": (0.0, 0.8, TABLE_M + 0.04)}
    _, buffer, events, _, _ = run_task(p, apples=apples, t_max_s=4.0, until_done=False)
    assert not buffer and not events


# --- tracking -------------------------------------------------------------------------------------------

def _still_body(depth_m: float) -> np.ndarray:
    p = Participant(seed=0)
    worker = Worker(p, layout(apples={}), seed=0)
    joints = worker.step(DT).joints.copy()
    camera = np.array([0.0, joints[0, 1] + depth_m, joints[0, 2]])  # in front of the worker, facing it
    return joints, camera


def test_tracking_noise_grows_with_depth_and_is_temporally_correlated():
    params = TrackingNoiseParams(dropout_rate_hz=0.0)
    spine = BODY_JOINTS.index("spine_mid")
    stds = {}
    for depth in (1.5, 3.0):
        joints, camera = _still_body(depth)
        tracker = TrackingNoise(camera, camera_forward=[0, -1, 0], seed=1, params=params)
        errs = np.array([tracker.observe(joints, DT).positions - joints for _ in range(6000)])
        e = errs[:, spine, :]
        d = float(tracker.depth(joints[spine:spine + 1])[0])
        stds[depth] = e.std(axis=0)
        expected = np.hypot(params.sigma_ref_m, params.jitter_ref_m) * (d / 1.5) ** 2
        np.testing.assert_allclose(e.std(axis=0), expected, rtol=0.15)
        assert np.abs(e.mean(axis=0)).max() < 0.35 * expected
        lag1 = np.mean([np.corrcoef(e[:-1, k], e[1:, k])[0, 1] for k in range(3)])
        slow, fast = params.sigma_ref_m ** 2, params.jitter_ref_m ** 2
        rho = (slow * np.exp(-DT / params.correlation_time_s) + fast * np.exp(-DT / params.jitter_correlation_time_s))
        assert lag1 == pytest.approx(rho / (slow + fast), abs=0.05)
        # Frame-to-frame differences are mostly the jitter: a still joint reads a few tenths of a m/s.
        speed = np.linalg.norm(np.diff(e, axis=0), axis=1) / DT
        step = np.sqrt(2 * (slow * (1 - np.exp(-DT / params.correlation_time_s))
                            + fast * (1 - np.exp(-DT / params.jitter_correlation_time_s)))) * (d / 1.5) ** 2 / DT
        assert np.sqrt(np.mean(speed ** 2)) == pytest.approx(np.sqrt(3) * step, rel=0.1)
    assert stds[3.0].mean() > 3.0 * stds[1.5].mean()
    # Hands jitter more than the trunk; 1-2 cm at 1.5 m for the trunk.
    joints, camera = _still_body(1.5)
    tracker = TrackingNoise(camera, camera_forward=[0, -1, 0], seed=2, params=params)
    sig = tracker.sigma(joints)
    assert 0.01 <= sig[spine] <= 0.02
    same_depth = tracker.sigma(np.repeat(joints[spine:spine + 1], len(BODY_JOINTS), axis=0))
    assert same_depth[BODY_JOINTS.index("hand_tip_right")] > same_depth[spine]


def test_tracking_is_seeded_and_flags_occluded_and_dropped_joints():
    joints, camera = _still_body(2.0)
    a = TrackingNoise(camera, seed=5)
    b = TrackingNoise(camera, seed=5)
    for _ in range(20):
        np.testing.assert_array_equal(a.observe(joints, DT).positions, b.observe(joints, DT).positions)
    # Occlusion: flagged, lower confidence, held near the last tracked position with larger noise.
    tracker = TrackingNoise(camera, seed=6, params=TrackingNoiseParams(dropout_rate_hz=0.0))
    for _ in range(30):
        tracker.observe(joints, DT)
    mask = np.zeros(len(BODY_JOINTS), bool)
    occluded = [BODY_JOINTS.index(n) for n in ("wrist_right", "hand_right", "hand_tip_right")]
    mask[occluded] = True
    moved = joints.copy()
    moved[occluded] += np.array([0.6, 0.0, 0.0])  # the hidden hand moves away; the tracker cannot see it
    out = [tracker.observe(moved, DT, occluded=mask) for _ in range(90)]
    for o in out:
        assert not o.tracked[occluded].any() and o.tracked[~mask].all()
        assert (o.confidence[occluded] < o.confidence[~mask].min()).all()
    held = np.mean([o.positions[occluded] for o in out[10:]], axis=0)
    to_last_seen = np.linalg.norm(held - joints[occluded], axis=1)
    to_hidden_truth = np.linalg.norm(held - moved[occluded], axis=1)
    assert (to_last_seen < 0.2).all() and (to_hidden_truth > 0.4).all()  # held where last seen
    inferred_err = np.array([o.positions[occluded] - joints[occluded] for o in out[10:]])
    seen_err = np.array([o.positions[~mask] - moved[~mask] for o in out[10:]])
    assert inferred_err.std() > 1.3 * seen_err.std()  # noisier than tracked joints
    sj = out[-1].skeleton_joints()
    assert [j.name for j in sj] == list(BODY_JOINTS) and not sj[occluded[0]].tracked
    # Dropouts happen now and then, by themselves, and are flagged.
    tracker = TrackingNoise(camera, seed=7, params=TrackingNoiseParams(dropout_rate_hz=0.5))
    flags = np.array([tracker.observe(joints, DT).tracked for _ in range(3000)])
    lost = 1.0 - flags.mean()
    assert 0.02 < lost < 0.3


def test_twin_worker_does_not_import_sapien():
    code = "import sys, twin.worker; assert 'sapien' not in sys.modules; print('ok')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 0, out.stderr


def test_head_turns_toward_what_the_active_hand_goes_for():
    p = population(4, 11)[1]
    _, _, _, states, apples0 = run_task(p, seed=3, t_max_s=10.0, until_done=False)
    gains = []
    for st in states:
        goal = {"reach": apples0.get(st.target_id), "carry": np.array(BUFFER)}.get(st.action)
        if goal is None:
            continue
        v = goal - st.joint("head")
        v /= np.linalg.norm(v)
        ahead = np.degrees(np.arccos(v @ np.array([0.0, 1.0, 0.0])))
        gazed = np.degrees(np.arccos(np.clip(v @ st.gaze_direction, -1.0, 1.0)))
        gains.append(ahead - gazed)
    assert len(gains) > 30 and np.median(gains) > 15.0  # the head turns most of the way (the eyes the rest)
