"""The learned detector's network in plain torch: (batch, 5, H, W) frames in (``learned.network_input``),
per-class centre heatmaps and box channels at 1/4 of the resolution out; its training targets and loss,
checkpoints, and its export to ONNX for onnxruntime (``learned.LearnedDetector`` runs it).

The network (CenterNet, Zhou et al., "Objects as Points", 2019, made small): two 3 x 3 convolutions of
stride 2 (to ``stem`` then ``width`` channels), three 3 x 3 convolutions of ``width`` channels at 1/4
resolution with dilations ``dilations`` (the receptive field reaches about 40 px, ten apples across at
the cell's camera), batch norm and ReLU after each; then two 1 x 1 heads: the heatmap (one channel per class, sigmoid)
and the box (offset of the centre in its cell, x and y, and the box's width and height, in cells).

Targets (``targets``): a Gaussian on each object's cell (the mean of its segmented pixels), its peak 1,
its spread ``max(SIGMA_MIN_CELLS, size / 6)``; an object with fewer than ``min_pixels`` pixels in view
is neither taught as an object nor as background (its cells are left out of the loss). The loss
(``loss``): CenterNet's focal loss on the heatmap (alpha 2, beta 4), plus the L1 error of the offset and
(weighted ``size_weight``) of the size at the objects' cells, each divided by the number of objects.

``onnx_bytes`` writes the graph with ``common.onnx_proto`` (opset 17: ``Conv``, ``Relu``, ``Sigmoid``;
each batch norm folded into its convolution); the batch, height and width axes are dynamic. ``tests/unit/perception/test_net.py`` checks
onnxruntime's output against torch's.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from common import onnx_proto as pb
from services.perception.learned import INPUT_CHANNELS, ONNX_BOX, ONNX_HEATMAP, ONNX_INPUT, STRIDE

SIGMA_MIN_CELLS = 0.7
"""The smallest spread of a target's Gaussian, in cells (an apple is about one cell across)."""
_PRIOR = 0.01
"""The heatmap's initial output everywhere (CenterNet's focal-loss prior)."""


@dataclass
class NetConfig:
    """The network's shape."""

    stem: int = 16
    """Channels of the first convolution (stride 2)."""
    width: int = 32
    """Channels of the second (stride 2) and of the three at 1/4 resolution."""
    dilations: tuple[int, int, int] = (1, 2, 1)
    """Dilation of each of the three 3 x 3 convolutions at 1/4 resolution."""

    def __post_init__(self) -> None:
        self.dilations = tuple(int(d) for d in self.dilations)  # type: ignore[assignment]
        if self.stem < 1 or self.width < 1 or len(self.dilations) != 3 or min(self.dilations) < 1:
            raise ValueError(f"stem and width must be >= 1 and dilations three values >= 1, got {self}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NetConfig:
        known = {f.name for f in fields(cls)}
        if set(d) - known:
            raise ValueError(f"unknown network fields {sorted(set(d) - known)} (known: {sorted(known)})")
        return cls(**d)


class DetectorNet(nn.Module):
    """``forward`` gives (heatmap probabilities, box); ``raw`` gives the heatmap's logits instead."""

    def __init__(self, n_classes: int, config: NetConfig | None = None) -> None:
        super().__init__()
        if n_classes < 1:
            raise ValueError(f"n_classes must be at least 1, got {n_classes}")
        self.n_classes = n_classes
        self.config = c = config or NetConfig()
        self.convs = nn.ModuleList([nn.Conv2d(INPUT_CHANNELS, c.stem, 3, stride=2, padding=1),
                                    nn.Conv2d(c.stem, c.width, 3, stride=2, padding=1)]
                                   + [nn.Conv2d(c.width, c.width, 3, padding=d, dilation=d) for d in c.dilations])  # fmt: skip
        self.norms = nn.ModuleList([nn.BatchNorm2d(conv.out_channels) for conv in self.convs])
        self.heatmap = nn.Conv2d(c.width, n_classes, 1)
        self.box = nn.Conv2d(c.width, 4, 1)
        with torch.no_grad():
            self.heatmap.bias.fill_(float(np.log(_PRIOR / (1 - _PRIOR))))

    def raw(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(batch, 5, H, W) -> heatmap logits (batch, C, H/4, W/4) and box (batch, 4, H/4, W/4)."""
        for conv, norm in zip(self.convs, self.norms, strict=True):
            x = F.relu(norm(conv(x)))
        return self.heatmap(x), self.box(x)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logits, box = self.raw(x)
        return torch.sigmoid(logits), box

    def folded(self) -> list[tuple[nn.Conv2d, np.ndarray, np.ndarray]]:
        """Each backbone convolution with its batch norm (its running statistics, as in ``eval()``) folded
        in: (the layer, for its shape, the weight and bias that give conv then norm in one)."""
        out = []
        for conv, norm in zip(self.convs, self.norms, strict=True):
            scale = (norm.weight / torch.sqrt(norm.running_var + norm.eps)).detach()
            w = conv.weight.detach() * scale[:, None, None, None]
            b = (conv.bias.detach() - norm.running_mean) * scale + norm.bias.detach()
            out.append((conv, w.cpu().numpy().astype(np.float32), b.cpu().numpy().astype(np.float32)))
        return out

    def weight_bytes(self) -> int:
        return sum(p.numel() * p.element_size() for p in self.parameters())


def save_checkpoint(net: DetectorNet, path: str | Path, extra: dict[str, Any] | None = None) -> None:
    torch.save({"config": net.config.to_dict(), "n_classes": net.n_classes, "state_dict": net.state_dict(),
                "extra": extra or {}}, path)  # fmt: skip


def load_checkpoint(path: str | Path) -> DetectorNet:
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    net = DetectorNet(int(ckpt["n_classes"]), NetConfig.from_dict(ckpt["config"]))
    net.load_state_dict(ckpt["state_dict"])
    return net.eval()


# --------------------------------------------------------------------------------------------------
# Targets and loss


def targets(object_pixels: np.ndarray, object_class: np.ndarray, object_box_px: np.ndarray,
            object_centre_px: np.ndarray, n_classes: int, cells: tuple[int, int], min_pixels: int
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One frame's training targets from its objects' labels (``scenes`` file format, one row an
    object) for a heatmap of ``cells`` (h, w): the heatmap (C, h, w) float32, the loss weight of each
    heatmap cell (C, h, w) bool (False around objects too little in view to be taught), the box target
    (4, h, w) float32 (offset x, y in the cell; width, height in cells) and where it applies (h, w) bool."""
    h, w = cells
    heat = np.zeros((n_classes, h, w), np.float32)
    weight = np.ones((n_classes, h, w), bool)
    box = np.zeros((4, h, w), np.float32)
    at = np.zeros((h, w), bool)
    rows, cols = np.arange(h)[:, None], np.arange(w)[None, :]
    for pixels, k, (u0, v0, u1, v1), (cu, cv) in zip(object_pixels, object_class, object_box_px, object_centre_px, strict=True):
        if pixels == 0:
            continue
        gu, gv = cu / STRIDE, cv / STRIDE
        j, i = int(np.floor(gu)), int(np.floor(gv))
        if not (0 <= i < h and 0 <= j < w):
            continue
        if pixels < min_pixels:
            weight[k, max(0, i - 1):i + 2, max(0, j - 1):j + 2] = False
            continue
        bw, bh = (u1 - u0) / STRIDE, (v1 - v0) / STRIDE
        sigma = max(SIGMA_MIN_CELLS, float(np.hypot(bw, bh)) / 6)
        g = np.exp(-((rows - i) ** 2 + (cols - j) ** 2) / (2 * sigma**2))
        heat[k] = np.maximum(heat[k], g.astype(np.float32))
        box[:, i, j] = (gu - j, gv - i, bw, bh)
        at[i, j] = True
    return heat, weight, box, at


@dataclass
class Losses:
    total: torch.Tensor
    heatmap: float
    offset: float
    size: float


def loss(logits: torch.Tensor, box: torch.Tensor, heat: torch.Tensor, weight: torch.Tensor, box_target: torch.Tensor,
         at: torch.Tensor, size_weight: float = 0.1) -> Losses:
    """CenterNet's loss over a batch: ``logits`` and ``heat``/``weight`` (B, C, h, w), ``box`` and
    ``box_target`` (B, 4, h, w), ``at`` (B, h, w) the objects' cells (see the module's doc)."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    positive = heat >= 1.0 - 1e-6
    log_p, log_not_p = F.logsigmoid(logits), F.logsigmoid(-logits)
    pos = -((1 - p) ** 2) * log_p * positive
    neg = -((1 - heat) ** 4) * p**2 * log_not_p * (~positive)
    n = positive.sum().clamp(min=1).float()
    focal = ((pos + neg) * weight).sum() / n
    mask = at[:, None].float()
    offset = (torch.abs(box[:, :2] - box_target[:, :2]) * mask).sum() / n
    size = (torch.abs(box[:, 2:] - box_target[:, 2:]) * mask).sum() / n
    total = focal + offset + size_weight * size
    return Losses(total, float(focal.detach()), float(offset.detach()), float(size.detach()))


# --------------------------------------------------------------------------------------------------
# ONNX


def onnx_bytes(net: DetectorNet, doc: str = "") -> bytes:
    """The serialised ONNX model of ``net``: input ``image`` (batch, 5, H, W) float32, outputs
    ``heatmap`` (batch, C, H/4, W/4) in [0, 1] and ``box`` (batch, 4, H/4, W/4); the batch, height and
    width axes are dynamic (a side not divisible by 4 gives ceil(ceil(side / 2) / 2) cells)."""
    inits: list[bytes] = []
    nodes: list[bytes] = []

    def conv(layer: nn.Conv2d, x: str, out: str, w: np.ndarray | None = None, b: np.ndarray | None = None) -> str:
        w = layer.weight.detach().cpu().numpy().astype(np.float32) if w is None else w
        b = layer.bias.detach().cpu().numpy().astype(np.float32) if b is None else b
        inits.extend([pb.tensor(f"{out}_W", w), pb.tensor(f"{out}_B", b)])
        pad, dil, stride = int(layer.padding[0]), int(layer.dilation[0]), int(layer.stride[0])
        nodes.append(pb.node("Conv", [x, f"{out}_W", f"{out}_B"], [out], out, kernel_shape=list(layer.kernel_size),
                             strides=[stride, stride], pads=[pad] * 4, dilations=[dil, dil], group=1))  # fmt: skip
        return out

    x = ONNX_INPUT
    for k, (layer, w, b) in enumerate(net.folded()):
        y = conv(layer, x, f"conv{k}", w, b)
        nodes.append(pb.node("Relu", [y], [f"relu{k}"], f"relu{k}"))
        x = f"relu{k}"
    nodes.append(pb.node("Sigmoid", [conv(net.heatmap, x, "heatmap_logits")], [ONNX_HEATMAP], "heatmap_sigmoid"))
    conv(net.box, x, ONNX_BOX)
    inputs = [pb.value_info(ONNX_INPUT, ["batch", INPUT_CHANNELS, "height", "width"])]
    outputs = [pb.value_info(ONNX_HEATMAP, ["batch", net.n_classes, "cells_y", "cells_x"]),
               pb.value_info(ONNX_BOX, ["batch", 4, "cells_y", "cells_x"])]  # fmt: skip
    return pb.model(nodes, inits, inputs, outputs, graph_name="perception_centernet",
                    model_version="perception-centernet/1", doc=doc)  # fmt: skip


def export_onnx(net: DetectorNet, path: str | Path, doc: str = "") -> Path:
    """Write ``onnx_bytes(net)`` to ``path``; returns the path."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(onnx_bytes(net, doc))
    return p
