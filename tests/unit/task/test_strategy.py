"""The control strategy: presence gating, occupied areas per strategy, target choice and flags."""

from __future__ import annotations

import numpy as np
import pytest

from common.layout import PICKING_V1 as L
from proto import Flag
from services.task.strategy import (Apple, Hand, OccupancyStats, choose_target, corrective_flag, likely_areas, likely_task_areas,
                                    occupied_areas, predicted_areas, present)

Z = L.table_height_m + 0.1
GATE = {"distance_m": 0.05, "speed_m_s": 0.2}


def hand(x, y, vx=0.0, vy=0.0, intent="unknown"):
    return Hand(np.array([x, y, Z]), np.array([vx, vy, 0.0]), intent)


def test_a_hand_counts_when_near_the_collaborative_region_or_moving_toward_it_fast():
    assert present(L, hand(0.3, 0.0), **GATE)  # inside area A
    assert present(L, hand(0.3, -0.16), **GATE)  # 4 cm from it
    assert not present(L, hand(0.3, -0.30), **GATE)  # resting in D
    assert present(L, hand(0.3, -0.30, vy=0.5), **GATE)  # fast toward the region
    assert not present(L, hand(0.3, -0.30, vy=0.1), **GATE)  # too slow
    assert not present(L, hand(0.3, -0.30, vy=-0.5), **GATE)  # fast, but away


def test_each_strategy_occupies_what_it_knows():
    hands = {"left": hand(0.35, 0.0), "right": hand(-0.1, -0.30, vy=0.05, intent="C")}
    assert occupied_areas(L, hands, "detection", **GATE) == set()
    assert occupied_areas(L, hands, "tracking", **GATE) == {"A"}
    # The right hand is not present by the gate (slow, far): its intent does not count either.
    assert occupied_areas(L, hands, "intent", **GATE) == {"A"}
    hands["right"] = hand(-0.1, -0.16, intent="C")  # near the region, predicted to reach C
    assert occupied_areas(L, hands, "intent", **GATE) == {"A", "C"}
    hands["left"] = hand(0.1, 0.0, intent="B")  # a hand in B takes both halves
    assert occupied_areas(L, hands, "tracking", **GATE) == {"BL", "BR"}
    assert occupied_areas(L, {"left": None, "right": None}, "intent", **GATE) == set()
    with pytest.raises(ValueError, match="strategy"):
        occupied_areas(L, hands, "psychic", **GATE)


def test_likely_areas_are_those_the_hand_is_expected_to_spend_min_frames_in():
    areas = ["A", "B", "C", "D", "E"]
    # 3 frames: A 0.1 + 0.4 + 0.6 = 1.1 frames, B 0.1 + 0.3 + 0.3 = 0.7, D 1.2 (not collaborative).
    probs = [0.1, 0.1, 0.0, 0.8, 0.0,
             0.4, 0.3, 0.0, 0.3, 0.0,
             0.6, 0.3, 0.0, 0.1, 0.0]  # fmt: skip
    assert likely_areas(probs, areas, 1.0) == {"A"}
    assert likely_areas(probs, areas, 0.7) == {"A", "B"}  # exactly the threshold counts
    assert likely_areas(probs, areas, 1.2) == set()  # D has 1.2 frames, but it is the worker's own
    assert likely_areas(probs, areas, 0.0) == set()  # off
    assert likely_areas(probs[:-1], areas, 0.5) == set()  # rows that do not match the areas
    assert likely_areas([], areas, 0.5) == set()
    assert likely_areas([float("nan")] + probs[1:], areas, 0.5) == set()
    # The columns are the message's areas, in its order.
    assert likely_areas(probs, ["C", "B", "A", "D", "E"], 1.0) == {"C"}


def test_under_intent_the_likely_areas_of_present_hands_are_kept_clear_without_fringe():
    near = hand(-0.1, -0.16)  # near the region, in no area
    likely = Hand(near.wrist_m, near.velocity_m_s, "non-collaborative", frozenset({"C"}))
    both = Hand(near.wrist_m, near.velocity_m_s, "A", frozenset({"B"}))
    assert likely_task_areas(L, {"right": likely}, **GATE) == {"C"}
    assert occupied_areas(L, {"right": likely}, "intent", **GATE) == set()  # held areas: the squeezed label only
    assert likely_task_areas(L, {"right": both}, **GATE) == {"BL", "BR"}
    assert occupied_areas(L, {"right": both}, "intent", **GATE) == {"A"}
    # A fringe is the squeezed label's alone: A's reaches BL, 12.5 cm from A's centre; B's own does not.
    assert occupied_areas(L, {"right": both}, "intent", **GATE, margin_m=0.15) == {"A", "BL"}
    assert predicted_areas(L, {"right": both}, **GATE) == {"A", "BL", "BR"}  # the motions keep clear of both
    far = Hand(np.array([0.3, -0.30, Z]), np.zeros(3), "non-collaborative", frozenset({"A"}))  # not present
    assert likely_task_areas(L, {"left": far}, **GATE) == set() and predicted_areas(L, {"left": far}, **GATE) == set()


def test_an_occupied_area_has_a_fringe_of_margin_m():
    near_bl = {"left": hand(0.30, 0.0), "right": None}  # in A, 5 cm from BL
    far_in_a = {"left": hand(0.45, 0.0), "right": None}  # in A, 20 cm from BL
    assert occupied_areas(L, near_bl, "tracking", **GATE, margin_m=0.15) == {"A", "BL"}
    assert occupied_areas(L, far_in_a, "tracking", **GATE, margin_m=0.15) == {"A"}
    assert occupied_areas(L, near_bl, "tracking", **GATE) == {"A"}  # no fringe by default
    # Intent: the fringe of the predicted area is measured from its centre (A's is 12.5 cm from BL;
    # B's centre lies on the BL-BR edge, 25 cm from A and C).
    headed_a = {"left": hand(0.45, -0.16, intent="A"), "right": None}
    assert occupied_areas(L, headed_a, "intent", **GATE, margin_m=0.15) == {"A", "BL"}
    assert occupied_areas(L, headed_a, "intent", **GATE, margin_m=0.10) == {"A"}
    headed_b = {"left": hand(0.0, -0.16, intent="B"), "right": None}
    assert occupied_areas(L, headed_b, "intent", **GATE, margin_m=0.15) == {"BL", "BR"}
    assert occupied_areas(L, headed_b, "intent", **GATE, margin_m=0.25) == {"A", "BL", "BR", "C"}
    # A hand outside the collaborative region occupies nothing by where it is, fringe or not.
    assert occupied_areas(L, {"left": hand(0.30, -0.16), "right": None}, "tracking", **GATE, margin_m=0.15) == set()
    with pytest.raises(ValueError, match="margin_m"):
        occupied_areas(L, near_bl, "tracking", **GATE, margin_m=-0.1)


def test_the_hand_counts_from_the_wrist_to_the_tip_when_the_tip_is_tracked():
    """Picking an apple at the near edge of A, the fingers are in it while the wrist is still in D."""
    wrist, tip = np.array([0.40, -0.22, Z]), np.array([0.40, -0.05, Z - 0.05])
    reaching = {"left": Hand(wrist, np.zeros(3), "non-collaborative", tip_m=tip), "right": None}
    wrist_only = {"left": Hand(wrist, np.zeros(3), "non-collaborative"), "right": None}
    assert Hand(wrist, np.zeros(3)).points().tolist() == [wrist.tolist()]
    pts = reaching["left"].points()
    assert len(pts) == 5 and np.allclose(pts[0], wrist) and np.allclose(pts[-1], tip)
    assert np.allclose(pts[2], (wrist + tip) / 2)
    assert present(L, reaching["left"], **GATE) and not present(L, wrist_only["left"], **GATE)
    for strategy in ("tracking", "intent"):
        assert occupied_areas(L, reaching, strategy, **GATE) == {"A"}
        assert occupied_areas(L, wrist_only, strategy, **GATE) == set()
    assert occupied_areas(L, reaching, "detection", **GATE) == set()
    # The fringe is measured from the wrist only: the tip 15 cm from BL adds no fringe.
    assert occupied_areas(L, reaching, "tracking", **GATE, margin_m=0.16) == {"A"}
    in_a = {"left": Hand(np.array([0.40, -0.05, Z]), np.zeros(3), tip_m=np.array([0.40, 0.10, Z])), "right": None}
    assert occupied_areas(L, in_a, "tracking", **GATE, margin_m=0.16) == {"A", "BL"}
    assert occupied_areas(L, in_a, "tracking", **GATE, margin_m=0.14) == {"A"}


def apple(i, x, y):
    return Apple(i, np.array([x, y, L.table_height_m + 0.035]))


APPLES = [apple(1, 0.40, 0.05), apple(2, 0.10, 0.0), apple(3, -0.10, 0.0), apple(4, -0.40, 0.05), apple(5, 0.30, -0.25)]


def test_targets_come_from_the_arm_s_free_areas_nearest_its_buffer():
    assert choose_target(L, "left", APPLES, occupied=set(), taken=set()).object_id == 1
    assert choose_target(L, "left", APPLES, occupied={"A"}, taken=set()).object_id == 2
    assert choose_target(L, "left", APPLES, occupied={"A"}, taken={2}) is None
    assert choose_target(L, "right", APPLES, occupied=set(), taken=set()).object_id == 4
    # the apple in D is the worker's: never a robot target
    assert all(choose_target(L, a, APPLES, occupied=set(), taken=set()).object_id != 5 for a in ("left", "right"))


def test_targets_away_from_the_worker_s_wrists_come_first():
    # A wrist 0.1 m from apple 1 (nearest the buffer): apple 2, 0.3 m away, is farther from it.
    wrist = [np.array([0.40, -0.05, Z])]
    kw = {"occupied": set(), "taken": set(), "avoid_m": wrist}
    assert choose_target(L, "left", APPLES, keep_away_m=0.4, **kw).object_id == 2
    # Beyond the keep-away distance the wrist no longer matters: nearest the buffer again.
    assert choose_target(L, "left", APPLES, keep_away_m=0.05, **kw).object_id == 1
    assert choose_target(L, "left", APPLES, keep_away_m=0.0, **kw).object_id == 1
    far = [np.array([-0.45, -0.3, Z])]
    assert choose_target(L, "left", APPLES, occupied=set(), taken=set(), avoid_m=far, keep_away_m=0.4).object_id == 1


def test_flags_correct_a_target_in_an_occupied_area():
    t, alt = APPLES[0], APPLES[1]
    common = {"target": t, "target_phase_open": True, "alternative": alt}
    assert corrective_flag(L, "left", arm_in_area=None, occupied=set(), **common) is Flag.GO
    assert corrective_flag(L, "left", arm_in_area=None, occupied={"A"}, **common) is Flag.SWITCH
    assert corrective_flag(L, "left", arm_in_area="A", occupied={"A"}, **common) is Flag.AVOID
    assert corrective_flag(L, "left", arm_in_area=None, occupied={"A"}, target=t, target_phase_open=True, alternative=None) is Flag.HOME
    # Over an occupied area with no apple free: up and out first, home after (not home from there).
    assert corrective_flag(L, "left", arm_in_area="A", occupied={"A"}, target=t, target_phase_open=True, alternative=None) is Flag.AVOID
    assert corrective_flag(L, "left", arm_in_area="BL", occupied={"A"}, target=t, target_phase_open=True, alternative=None) is Flag.HOME
    # after the grasp the target cannot change
    assert corrective_flag(L, "left", arm_in_area="A", occupied={"A"}, target=t, target_phase_open=False, alternative=alt) is Flag.GO


def test_occupancy_stats_count_the_areas_occupied_and_the_arms_free_apples():
    stats = OccupancyStats()
    in_a, in_c = Apple(1, np.array([0.4, 0.0, 0.79])), Apple(2, np.array([-0.4, 0.0, 0.79]))
    stats.count(L, {"A"}, {"A", "BL"}, [in_a, in_c], ["left", "right"])  # A held: the left arm has none free
    stats.count(L, set(), {"BL"}, [in_a], ["left", "right"])  # A free again; C's apple gone
    stats.count(L, set(), set(), [], ["left", "right"])
    assert stats.decisions == 3
    assert stats.seen == {"A": 1} and stats.held == {"A": 1, "BL": 2}
    assert stats.some == {"left": 2, "right": 1} and stats.free == {"left": 1, "right": 1}
    assert stats.summary(2.0) == (
        "areas occupied, share of 3 decisions (by the hands then / with the 2 s hold after them): "
        "A 0.33 / 0.33, BL 0.00 / 0.67, BR 0.00 / 0.00, C 0.00 / 0.00; an apple in the arm's areas / one in an area "
        "not occupied: left 0.67 / 0.33, right 0.33 / 0.33")
