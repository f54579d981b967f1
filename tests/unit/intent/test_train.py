"""Training the intent networks: participant split, normaliser fit, the loss going down, reproducibility,
the ``train`` command's artefacts, the search candidates and the plots."""

from __future__ import annotations

import argparse
import io
import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
import pytest
import torch

from services.intent import dataset as intent_dataset
from services.intent import search, train
from services.intent.evaluate import confusion_plot, hand_windows, line_plot
from services.intent.features import Normaliser
from services.intent.model import IntentModelConfig, load_checkpoint

TINY = IntentModelConfig(units=12, batch_size=32, max_epochs=6, patience=6)


@pytest.fixture(scope="module")
def small_set() -> intent_dataset.IntentDataset:
    """Three training participants, 45 simulated seconds each."""
    return intent_dataset.generate(intent_dataset.train_participants(3), 300, seed=3)


@pytest.fixture(scope="module")
def split(small_set) -> tuple[list[int], list[int]]:
    return train.split_participants(small_set.participant, 1, seed=0)


def test_split_holds_out_whole_participants(small_set, split) -> None:
    train_people, val_people = split
    assert len(val_people) == 1 and len(train_people) == 2
    assert set(train_people) | set(val_people) == {int(p) for p in np.unique(small_set.participant)}
    assert not set(train_people) & set(val_people)
    assert train.split_participants(small_set.participant, 1, seed=0) == split
    others = {tuple(train.split_participants(small_set.participant, 1, seed=s)[1]) for s in range(8)}
    assert len(others) > 1  # the seed picks who is held out
    for people in (train_people, val_people):
        w = hand_windows(small_set, "right", people, 10, 7)
        assert len(w) > 0 and set(np.unique(w.who).tolist()) <= set(people)
    with pytest.raises(ValueError):
        train.split_participants(small_set.participant, 3, seed=0)


def test_normaliser_is_fitted_on_training_participants_only(small_set, split) -> None:
    train_people, val_people = split
    norm = train.fit_normaliser(small_set, "left", train_people)
    h = small_set.hand("left")
    mine = np.isin(h.participant, np.asarray(train_people, dtype=h.participant.dtype)) & h.valid
    expected = Normaliser.fit(h.features[mine])
    assert np.array_equal(norm.lo, expected.lo) and np.array_equal(norm.hi, expected.hi)
    everyone = Normaliser.fit(h.features[h.valid])
    assert not (np.array_equal(norm.lo, everyone.lo) and np.array_equal(norm.hi, everyone.hi))


def test_a_short_run_reduces_the_loss(tmp_path: Path, small_set, split) -> None:
    torch.set_num_threads(1)
    _, data = train.prepare_hand(small_set, "right", *split, TINY)
    log = io.StringIO()
    res = train.train_hand(*data, TINY, seed=0, progress=train.Progress("right", stream=log),
                           checkpoint=tmp_path / "best.pt")
    losses = [r["train_loss"] for r in res.history]
    assert len(res.history) == TINY.max_epochs
    assert losses[-1] < 0.7 * losses[0]
    assert res.best["val_loss"] < res.history[0]["val_loss"]
    assert res.best_epoch == 1 + int(np.argmin([r["val_loss"] for r in res.history]))
    # Not a terminal: one line an epoch.
    assert log.getvalue().count("\n") == TINY.max_epochs and "right epoch 6/6" in log.getvalue()
    # The network kept is the best epoch's: its validation loss is the best one recorded.
    x_val, y_val = torch.from_numpy(data[2]), torch.from_numpy(data[3])
    logits = train.predict_logits(res.net, x_val)
    loss = torch.nn.functional.cross_entropy(logits.reshape(-1, 5), y_val.reshape(-1))
    assert float(loss) == pytest.approx(res.best["val_loss"], rel=1e-5)
    # ... and the checkpoint written as training went is that network.
    saved = load_checkpoint(tmp_path / "best.pt")
    assert all(torch.equal(p, q) for p, q in zip(saved.state_dict().values(), res.net.state_dict().values()))


def test_training_is_reproducible_and_early_stopping_stops(small_set, split) -> None:
    torch.set_num_threads(1)
    _, data = train.prepare_hand(small_set, "left", *split, TINY)
    cfg = replace(TINY, max_epochs=3)
    a, b = (train.train_hand(*data, cfg, seed=5) for _ in range(2))
    assert [r["val_loss"] for r in a.history] == [r["val_loss"] for r in b.history]
    assert all(torch.equal(p, q) for p, q in zip(a.net.state_dict().values(), b.net.state_dict().values()))
    # A learning rate far too large: no improvement after the first epoch, so patience 1 stops at epoch 2.
    wild = train.train_hand(*data, replace(TINY, learning_rate=5.0, patience=1, max_epochs=20), seed=5)
    assert wild.stopped_early and len(wild.history) < 20 and len(wild.history) == wild.best_epoch + 1


def test_train_command_writes_the_model_folder(tmp_path: Path, small_set) -> None:
    data = intent_dataset.save_dataset(small_set, tmp_path / "train.npz")
    parser = argparse.ArgumentParser()
    train.add_arguments(parser)
    out = tmp_path / "model"
    args = parser.parse_args(["--quick", "--data", str(data), "--out", str(out), "--checkpoints",
                              str(tmp_path / "ckpt"), "--seed", "4", "--jobs", "1", "--note", "a test"])
    assert train.run(args) == 0
    meta = json.loads((out / "model.json").read_text())
    assert meta["format"] == "hrcell-intent-model/1" and meta["seed"] == 4 and meta["notes"] == ["a test"]
    assert meta["config"]["units"] == train.QUICK_CONFIG["units"] and (meta["past"], meta["future"]) == (10, 7)
    assert meta["areas"] == ["A", "B", "C", "D", "E"] and meta["period_s"] == 0.15
    assert meta["features"]["left"] == ["shoulder_left", "shoulder_right", "elbow_left", "wrist_left"]
    assert meta["dataset"]["meta"]["format"] == intent_dataset.FORMAT and meta["dataset"]["path"] == str(data)
    assert meta["command"] and (meta["jobs"], meta["threads_per_job"]) == (1, 1)
    assert len(meta["split"]["val_participants"]) == 1
    norms = json.loads((out / "normaliser.json").read_text())
    for hand in ("left", "right"):
        m = meta["metrics"][hand]
        assert len(m["history"]) == m["epochs_run"]
        # The best epoch is the one of least validation loss (the exported weights are its).
        losses = [row["val_loss"] for row in m["history"]]
        assert m["best_epoch"] == m["history"][int(np.argmin(losses))]["epoch"]
        assert (out / f"training_curve_{hand}.png").stat().st_size > 0
        assert (tmp_path / "ckpt" / f"{hand}.pt").exists()
        sess = ort.InferenceSession(str(out / f"{hand}.onnx"), providers=["CPUExecutionProvider"])
        x = Normaliser.from_json(norms[hand]).apply(np.zeros((2, 10, 12), np.float32))
        probs = sess.run(["probs"], {"x": x})[0]
        assert probs.shape == (2, 7, 5) and np.allclose(probs.sum(-1), 1, atol=1e-5)


def test_search_candidates() -> None:
    base = IntentModelConfig()
    values = {"units": [16, 30, 64], "dropout": [0.0, 0.1]}
    one_at_a_time = search.candidates(base, values, grid=False)
    assert one_at_a_time[0] == base and len(one_at_a_time) == 4  # base, units 16 and 64, dropout 0
    assert {(c.units, c.dropout) for c in one_at_a_time} == {(30, 0.1), (16, 0.1), (64, 0.1), (30, 0.0)}
    grid = search.candidates(base, values, grid=True)
    assert len(grid) == 6 and len(set(map(repr, grid))) == 6


@pytest.mark.parametrize("use_matplotlib", [True, False])
def test_plots_are_pngs(tmp_path: Path, use_matplotlib: bool) -> None:
    lines = line_plot(tmp_path / "l.png", {"a": ([1, 2, 3], [0.5, 0.7, None]), "b": ([1, 2, 3], [0.2, 0.1, 0.3])},
                      title="t", xlabel="x", ylabel="y", ylim=(0, 1), use_matplotlib=use_matplotlib)
    matrix = confusion_plot(tmp_path / "c.png", np.array([[5, 1], [0, 3]]), ["A", "B"], title="c",
                            use_matplotlib=use_matplotlib)
    for path in (lines, matrix):
        img = cv2.imread(str(path))
        assert img is not None and img.shape[0] > 100 and img.shape[1] > 100
        assert len(np.unique(img.reshape(-1, 3), axis=0)) > 3  # something was drawn
