"""HRC-IMC eq. 6 against hand-computed values; the superposition of the links' forces; the safety state
from the superposed force and its duration."""

from __future__ import annotations

import numpy as np
import pytest

from proto.safety import SafetyLevel
from services.safety.config import ForceConfig
from services.safety.force import LevelTracker, distinct_contacts, force_speed_scale, superposed_force, virtual_force

# F_e = 100 N, k_a = 0.2 m, k_b = 0.1 m, k_c = 1: F_vt = 100 / (1 + ((d - 0.1) / 0.2)^2).
PAPER_FORM = ForceConfig(force_e_n=100.0, k_a_m=0.2, k_b_m=0.1, k_c=1.0, warning_force_n=30.0, danger_force_n=80.0)


@pytest.mark.parametrize(
    ("distance_m", "expected_n"),
    [
        (0.1, 100.0),  # d = k_b: the peak F_e
        (0.3, 50.0),  # d = k_b + k_a: half of it
        (0.5, 100.0 / (1 + 2.0**2)),  # (0.4 / 0.2)^2 = 4 -> 20 N
        (0.7, 100.0 / (1 + 3.0**2)),  # 10 N
        (0.0, 100.0),  # nearer than k_b (and touching): held at F_e
        (-0.05, 100.0),  # overlap
    ],
)
def test_eq6_against_hand_computed_values(distance_m, expected_n):
    assert float(virtual_force(distance_m, PAPER_FORM)) == pytest.approx(expected_n)


def test_eq6_steepness_and_the_defaults():
    steep = ForceConfig(force_e_n=100.0, k_a_m=0.2, k_b_m=0.1, k_c=2.0)
    # ((0.5 - 0.1) / 0.2)^(2 * 2) = 2^4 = 16 -> 100 / 17.
    assert float(virtual_force(0.5, steep)) == pytest.approx(100.0 / 17.0)
    d = ForceConfig()  # F_e 140 N, k_a 0.15 m, k_b 0.05 m, k_c 2
    assert float(virtual_force(0.20, d)) == pytest.approx(70.0)
    assert float(virtual_force(0.35, d)) == pytest.approx(140.0 / (1 + 2.0**4))
    forces = virtual_force(np.linspace(0.05, 1.5, 50), d)
    assert np.all(np.diff(forces) < 0)  # it only falls with distance


def test_the_superposed_force_is_the_vector_sum_of_the_links_forces():
    # Two links pushed the same way add up; a third pushed the opposite way takes its force off.
    f = superposed_force([30.0, 20.0, 10.0], [[1, 0, 0], [1, 0, 0], [-1, 0, 0]])
    np.testing.assert_allclose(f, [40.0, 0.0, 0.0])
    # Perpendicular pushes: 3-4-5.
    assert np.linalg.norm(superposed_force([3.0, 4.0], [[1, 0, 0], [0, 1, 0]])) == pytest.approx(5.0)
    np.testing.assert_allclose(superposed_force([], np.zeros((0, 3))), [0, 0, 0])


def test_bodies_close_together_are_one_contact_region():
    # Wrist, gripper and forearm end within a few cm of each other count once, by the nearest; the
    # elbow, 0.3 m up the arm, is another region.
    d = [0.12, 0.10, 0.11, 0.25]
    points = [[0.0, 0.0, 0.0], [0.03, 0.0, 0.0], [0.0, 0.05, 0.0], [0.0, 0.0, 0.3]]
    assert distinct_contacts(d, points, 0.2).tolist() == [False, True, False, True]
    assert distinct_contacts(d, points, 0.0).all()
    assert not distinct_contacts([np.inf, np.inf], [[0, 0, 0], [1, 0, 0]], 0.2).any()
    with pytest.raises(ValueError, match="contact_spacing_m"):
        ForceConfig(contact_spacing_m=-0.1)


def test_levels_rise_at_once_and_fall_after_the_release_time():
    cfg = ForceConfig(warning_force_n=30.0, danger_force_n=100.0, danger_after_s=0.0, release_s=0.2)
    tr = LevelTracker(cfg)
    assert tr.update(10.0, 0.00) is SafetyLevel.SAFE
    assert tr.update(30.0, 0.05) is SafetyLevel.WARNING  # at the threshold
    assert tr.update(120.0, 0.10) is SafetyLevel.DANGER
    assert tr.update(50.0, 0.20) is SafetyLevel.DANGER  # held: below danger for 0.1 s only
    assert tr.update(50.0, 0.31) is SafetyLevel.WARNING  # 0.21 s since the last DANGER
    assert tr.update(5.0, 0.40) is SafetyLevel.WARNING
    assert tr.update(5.0, 0.52) is SafetyLevel.SAFE


def test_a_warning_held_long_enough_becomes_danger():
    cfg = ForceConfig(warning_force_n=30.0, danger_force_n=100.0, danger_after_s=1.0, release_s=0.0)
    tr = LevelTracker(cfg)
    levels = [tr.update(40.0, k / 10) for k in range(10)]
    assert levels == [SafetyLevel.WARNING] * 10  # 0.0 .. 0.9 s
    assert tr.update(40.0, 1.0) is SafetyLevel.DANGER and tr.duration_s == pytest.approx(1.0)
    # The duration restarts once the force falls below the warning threshold.
    assert tr.update(10.0, 1.3) is SafetyLevel.SAFE and tr.duration_s == 0.0
    assert tr.update(40.0, 1.4) is SafetyLevel.WARNING and tr.duration_s == 0.0


def test_the_force_speed_scale():
    cfg = ForceConfig(warning_force_n=40.0, danger_force_n=140.0, warning_max_scale=0.6)
    assert force_speed_scale(SafetyLevel.SAFE, 10.0, cfg) == 1.0
    assert force_speed_scale(SafetyLevel.WARNING, 40.0, cfg) == pytest.approx(0.6)
    assert force_speed_scale(SafetyLevel.WARNING, 90.0, cfg) == pytest.approx(0.3)
    # Held at WARNING while the force has already dropped: no more than the warning's top speed.
    assert force_speed_scale(SafetyLevel.WARNING, 5.0, cfg) == pytest.approx(0.6)
    assert force_speed_scale(SafetyLevel.DANGER, 5.0, cfg) == 0.0


def test_bad_force_settings_are_refused():
    with pytest.raises(ValueError, match="warning_force_n"):
        ForceConfig(warning_force_n=200.0, danger_force_n=140.0)
    with pytest.raises(ValueError, match="k_a_m"):
        ForceConfig(k_a_m=0.0)


def test_the_exposure_counts_while_the_arm_moves_and_restarts_when_it_has_stood_still():
    cfg = ForceConfig(warning_force_n=30.0, danger_force_n=100.0, danger_after_s=1.0, release_s=0.2)
    tr = LevelTracker(cfg)
    for k in range(10):
        tr.update(40.0, k / 10, moving=k < 5)  # 0.4 s moving, then still
    # Still from 0.5 s on: the exposure stopped at 0.4 s, then restarted once still for 0.2 s.
    assert tr.duration_s == 0.0 and tr.level is SafetyLevel.WARNING
    levels = [tr.update(40.0, 1.0 + k / 10, moving=True) for k in range(12)]
    # Moving again from 0.9 s (an interval counts as the arm was at its end): 1.0 s of motion at 1.9 s.
    assert levels[:9] == [SafetyLevel.WARNING] * 9 and levels[9] is SafetyLevel.DANGER
    # The arm stops for the DANGER: after standing still for release_s, the worker is no longer
    # exposed to its motion, and the level falls back to WARNING (the arm goes on, slowly).
    t = 2.2
    out = []
    for k in range(6):
        out.append(tr.update(40.0, t + k / 10, moving=False))
    assert out[0] is SafetyLevel.DANGER and out[-1] is SafetyLevel.WARNING
    # A force at the danger threshold stops it whatever it does.
    assert tr.update(120.0, 3.0, moving=False) is SafetyLevel.DANGER
