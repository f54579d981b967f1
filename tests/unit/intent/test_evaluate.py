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
