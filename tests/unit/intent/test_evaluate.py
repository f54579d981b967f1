"""The evaluation's metrics on hand-made predictions."""

from __future__ import annotations

import numpy as np
import pytest

from services.intent.evaluate import method_metrics

A, B, C, D, E = range(5)


def test_metrics_per_horizon_squeezed_and_by_the_onset_of_the_visit():
    true = np.array([
        [D, D, D, D, D, D, D],  # no visit: non-collaborative
        [A, A, A, A, D, D, D],  # in A now: A
        [D, D, B, B, B, B, B],  # a visit to B from t+3: B
        [D, D, D, D, D, C, C],  # two frames of C: non-collaborative, onset t+6
    ])  # fmt: skip
    pred = np.array([
        [D, D, D, D, D, D, D],  # right
        [A, A, A, D, D, D, D],  # A three times: right
        [D, D, D, D, D, D, D],  # misses the reach: wrong
        [D, D, D, D, D, D, D],  # right (non-collaborative)
    ])  # fmt: skip
    m = method_metrics(pred, true)
    assert m["per_horizon"] == pytest.approx([1.0, 1.0, 0.75, 0.5, 0.75, 0.5, 0.5])
    assert m["squeezed"] == pytest.approx(0.75)
    assert m["squeezed_recall"]["B"] == 0.0 and m["squeezed_recall"]["A"] == 1.0
    assert m["squeezed_by_onset"] == {
        0: {"windows": 1, "squeezed": 1.0}, 1: {"windows": 1, "squeezed": 1.0},
        3: {"windows": 1, "squeezed": 0.0}, 6: {"windows": 1, "squeezed": 1.0},
    }  # fmt: skip
    with pytest.raises(ValueError, match="both be"):
        method_metrics(pred[:, :3], true)


def test_entry_warnings_score_how_early_each_rule_names_the_area_a_hand_enters():
    from services.intent.evaluate import entry_warnings

    A, B, D = 0, 1, 3
    probs = np.zeros((3, 3, 5))
    probs[0, :, A], probs[0, :, D] = 0.6, 0.4  # argmax A, A, A: squeezed A; A 1.8 frames
    probs[1, :, A], probs[1, :, D] = 0.4, 0.6  # argmax D: squeezed non-collaborative; A 1.2 frames
    probs[2, :, B], probs[2, :, D] = 0.35, 0.65  # B 1.05 frames, never entered
    current = np.array([D, D, D])
    y = np.array([[A, A, A], [D, A, A], [D, D, D]])
    w = entry_warnings(probs, current, y, step_s=0.15, likely_frames=(1.0, 1.6))
    assert w["lead_s"] == [0.15, 0.3, 0.45] and w["entries_by_lead"] == [1, 1, 0]
    assert w["squeezed"]["recall_by_lead"] == [1.0, 0.0, None]
    assert w["likely_1"]["recall_by_lead"] == [1.0, 1.0, None]
    assert w["likely_1.6"]["recall_by_lead"] == [1.0, 0.0, None]
    # No entry: A in window 3; B and C in all three: 7 window-areas, of which window 3's B is named at 1.0.
    assert w["squeezed"]["false_alarm"] == 0.0 and w["likely_1"]["false_alarm"] == pytest.approx(1 / 7)
    assert w["likely_1.6"]["false_alarm"] == 0.0
    # A hand already in the area is no entry, whatever follows.
    w = entry_warnings(probs[:1], np.array([A]), y[:1], step_s=0.15, likely_frames=(1.0,))
    assert w["entries_by_lead"] == [0, 0, 0] and w["squeezed"]["false_alarm"] == 0.0
