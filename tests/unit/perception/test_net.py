"""The learned detector's network: its ONNX export against torch through onnxruntime, its targets and loss."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from services.perception.learned import ONNX_BOX, ONNX_HEATMAP, ONNX_INPUT
from services.perception.net import (
    DetectorNet, NetConfig, export_onnx, load_checkpoint, loss, onnx_bytes, save_checkpoint, targets,
)


def _net(n_classes: int = 1, seed: int = 0, **cfg: object) -> DetectorNet:
    torch.manual_seed(seed)
    net = DetectorNet(n_classes, NetConfig(**cfg))
    # Spread the weights so that units saturate somewhere: a wrong padding, dilation or stride would show.
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(2.0)
        net.heatmap.bias.zero_()  # not the training prior (all near 0), so that the heatmap varies
        for norm in net.norms:  # batch norms that have seen data: folding them into the convolutions shows
            norm.running_mean.uniform_(-0.5, 0.5)
            norm.running_var.uniform_(0.5, 2.0)
            norm.bias.uniform_(-0.3, 0.3)
    return net.eval()


@pytest.mark.parametrize("classes,cfg", [(1, {}), (3, {"stem": 8, "width": 12, "dilations": (2, 3, 1)})])
def test_onnx_matches_torch(classes: int, cfg: dict) -> None:
    net = _net(classes, **cfg)
    sess = ort.InferenceSession(onnx_bytes(net), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(1)
    for shape in ((1, 5, 240, 320), (2, 5, 96, 128), (1, 5, 37, 53)):  # batch, height and width are dynamic
        x = rng.normal(0, 1.5, shape).astype(np.float32)
        heat, box = sess.run([ONNX_HEATMAP, ONNX_BOX], {ONNX_INPUT: x})
        with torch.no_grad():
            t_heat, t_box = net(torch.from_numpy(x))
        cells = (-(-(-(-shape[2] // 2)) // 2), -(-(-(-shape[3] // 2)) // 2))
        assert heat.shape == (shape[0], classes, *cells) and box.shape == (shape[0], 4, *cells)
        assert np.abs(heat - t_heat.numpy()).max() < 1e-5
        assert np.abs(box - t_box.numpy()).max() < 1e-4 * max(1.0, np.abs(box).max())
    assert heat.std() > 0.05 and box.std() > 0.05  # the outputs vary: the comparison compares something


def test_onnx_file_and_checkpoint_round_trip(tmp_path: Path) -> None:
    net = _net(2)
    path = export_onnx(net, tmp_path / "m.onnx", doc="test")
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    (inp,), outs = sess.get_inputs(), sess.get_outputs()
    assert (inp.name, inp.shape[1]) == (ONNX_INPUT, 5) and [o.name for o in outs] == [ONNX_HEATMAP, ONNX_BOX]
    assert path.stat().st_size < 1_000_000 and net.weight_bytes() < 1_000_000
    save_checkpoint(net, tmp_path / "m.pt")
    again = load_checkpoint(tmp_path / "m.pt")
    x = torch.randn(1, 5, 48, 64)
    with torch.no_grad():
        assert torch.equal(net(x)[0], again(x)[0])
    with pytest.raises(ValueError, match="n_classes"):
        DetectorNet(0)


def test_targets_mark_each_object_in_view_and_leave_out_the_barely_seen() -> None:
    # Three apples: one well in view at pixel (10.5, 6.5), one with 2 px in view, one hidden.
    pixels = np.array([12, 2, 0])
    classes = np.array([0, 0, 0])
    boxes = np.array([[8, 4, 13, 9], [30, 20, 32, 21], [np.nan] * 4], float)
    centres = np.array([[10.5, 6.5], [31.0, 20.5], [np.nan, np.nan]], float)
    heat, weight, box, at = targets(pixels, classes, boxes, centres, 1, (10, 12), min_pixels=5)
    assert heat.shape == weight.shape == (1, 10, 12) and box.shape == (4, 10, 12)
    assert np.argwhere(heat[0] == 1.0).tolist() == [[1, 2]] and np.argwhere(at).tolist() == [[1, 2]]
    np.testing.assert_allclose(box[:, 1, 2], [10.5 / 4 - 2, 6.5 / 4 - 1, 5 / 4, 5 / 4])
    assert 0 < heat[0, 1, 3] < 1 and heat[0, 9, 0] < 1e-6  # a Gaussian around it, nothing far off
    assert not weight[0, 4:7, 6:9].any() and weight.sum() == 120 - 9  # the 2 px apple: out of the loss


def test_the_loss_rewards_the_right_heatmap() -> None:
    heat = torch.zeros(1, 1, 6, 6)
    heat[0, 0, 2, 3] = 1.0
    weight = torch.ones(1, 1, 6, 6, dtype=torch.bool)
    at = torch.zeros(1, 6, 6, dtype=torch.bool)
    at[0, 2, 3] = True
    box_target = torch.zeros(1, 4, 6, 6)
    box_target[0, :, 2, 3] = torch.tensor([0.5, 0.5, 1.0, 1.0])
    good = torch.full((1, 1, 6, 6), -6.0)
    good[0, 0, 2, 3] = 6.0
    bad = torch.full((1, 1, 6, 6), -6.0)
    bad[0, 0, 4, 1] = 6.0
    box = box_target.clone()
    right, wrong = loss(good, box, heat, weight, box_target, at), loss(bad, box, heat, weight, box_target, at)
    assert float(right.total) < 0.01 < 1.0 < float(wrong.total)
    off = loss(good, box + 0.5, heat, weight, box_target, at)
    assert off.offset == pytest.approx(1.0) and off.size == pytest.approx(1.0)
