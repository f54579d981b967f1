"""Training the learned detector on a tiny rendered set: the loss falls, the exported model runs as torch did."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from common.layout import PICKING_V1
from services.perception.learned import (
    InputNormalisation, LearnedConfig, LearnedDetector, height_above_bench, network_input,
)
from services.perception.net import DetectorNet, NetConfig, targets
from services.perception.train import (
    Prepared, TrainConfig, crop_origins, prepare, train, training_batch, validate, write_model,
)
from tests.fixtures.perception_scenes import scenes
from twin.render import render_error


def test_a_mirrored_crop_keeps_its_targets_on_its_objects() -> None:
    # One frame of 16 x 8 px (4 x 2 cells) with an apple centred at pixel (5.0, 2.0): cell (0, 1), offset (0.25, 0.5).
    inputs = np.zeros((1, 5, 8, 16), np.float16)
    inputs[0, 3, 1:3, 4:6] = 1.0
    heat, weight, box, at = targets(np.array([6]), np.array([0]), np.array([[4.0, 1.0, 6.0, 3.0]]), np.array([[5.0, 2.0]]),
                                    1, (2, 4), min_pixels=5)  # fmt: skip
    data = Prepared(inputs, heat[None].astype(np.float16), weight[None], box[None], at[None])
    cfg = TrainConfig(crop_px=(16, 8), colour_gain=0.0, colour_shift=0.0)
    seen = set()
    for seed in range(8):
        x, h, _, b, a = training_batch(data, np.array([0]), np.array([[0, 0]]), cfg, InputNormalisation(), np.random.default_rng(seed))
        (cell,) = np.argwhere(a[0].numpy()).tolist()
        assert h[0, 0, cell[0], cell[1]] == 1.0
        # The object's pixels and its cell agree: where the height channel rises, the offset points.
        cols = np.nonzero(x[0, 3].numpy().any(axis=0))[0]
        assert (cell[1] + float(b[0, 0, cell[0], cell[1]])) * 4 == pytest.approx(cols.mean() + 0.5)
        seen.add(cell[1])
    assert seen == {1, 2}  # both as rendered and mirrored


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="multiples of 4"):
        TrainConfig(crop_px=(130, 96))
    with pytest.raises(ValueError, match="epochs"):
        TrainConfig(epochs=0)


@pytest.mark.skipif(render_error() is not None, reason=f"no renderer: {render_error()}")
def test_a_short_run_reduces_the_loss_and_exports_what_it_trained(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    s = scenes("train", 12)
    cfg = TrainConfig(epochs=6, batch_size=2, learning_rate=5e-3)
    origins = crop_origins(s, cfg, np.random.default_rng(0))
    assert (origins % 4 == 0).all() and (origins[:, 0] <= 320 - 128).all() and (origins[:, 1] <= 240 - 96).all()
    fit, held = s.subset(range(9)), s.subset(range(9, 12))
    net, result = train(fit, held, cfg, seed=0, net_config=NetConfig(stem=8, width=16), checkpoint=tmp_path / "best.pt")
    assert len(result["history"]) == cfg.epochs and (tmp_path / "best.pt").exists()
    # The loss on the training frames, whole: the trained network's against its initial one's.
    torch.manual_seed(0)
    untrained = DetectorNet(len(fit.classes), NetConfig(stem=8, width=16))
    frames = prepare(fit, InputNormalisation(), cfg.min_pixels)
    before = validate(untrained, fit, frames, fit.classes, LearnedConfig(), cfg, 0.5)["loss"]
    after = validate(net, fit, frames, fit.classes, LearnedConfig(), cfg, 0.5)["loss"]
    assert after < 0.8 * before, (before, after)
    folder = write_model(net, tmp_path / "model", s.classes, InputNormalisation(), {"seed": 0, "command": "test"})
    det = LearnedDetector(PICKING_V1, LearnedConfig(model_dir=str(folder)))
    assert det.meta.training["seed"] == 0 and det.classes == s.classes and [c.name for c in s.classes] == ["apple", "shoe_sole", "box"]
    height, _, valid = height_above_bench(s.depth_mm[10], s.info(10), PICKING_V1.table_height_m)
    x = network_input(s.rgb[10], height, valid, det.meta.normalisation)
    heat, box = det.run_network(x)
    with torch.no_grad():
        t_heat, t_box = net(torch.from_numpy(x[None]))
    assert np.abs(heat - t_heat[0].numpy()).max() < 1e-5 and np.abs(box - t_box[0].numpy()).max() < 1e-4
    assert isinstance(det.detect(s.rgb[10], s.depth_mm[10], s.info(10)), list)
