"""HIP's encoder-decoder GRU for one hand: normalised (batch, past, 12) windows in, (batch, future, 5)
area probabilities out; its hyperparameters, checkpoints and export to ONNX for onnxruntime.

The network (HIP §III.B, Table I): an encoder of ``layers`` GRU layers of ``units`` units reads the
``past`` frames; a decoder of as many GRU layers, started from the encoder's final state of each layer,
is unrolled for ``future`` steps; a dense layer maps each decoder output to 5 logits and a softmax gives
the row of class probabilities. The paper does not say what the decoder reads at each step. Here it
reads the encoder's last output (the top layer's state at frame t) repeated ``future`` times: the
decoder is not fed its own predictions, so training and inference see the same inputs and one call
predicts all steps. Dropout (10%) acts between stacked GRU layers and before the dense layer, in
training only.

``export_onnx`` writes the ONNX graph itself with ``common.onnx_proto`` (opset 17: ``GRU`` with
``linear_before_reset=1``, which is PyTorch's GRU, ``Expand``, ``MatMul``, ``Softmax``) from the trained
weights. ``torch.onnx.export`` would need the ``onnx`` package, which this environment does not have; the
graph is small and fixed, and ``tests/unit/intent/test_model.py`` checks onnxruntime's output against torch's.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from common import onnx_proto as pb
from proto.intent import INTENT_AREAS

FEATURES_PER_FRAME = 12
ONNX_OPSET = pb.OPSET
ONNX_INPUT = "x"
ONNX_OUTPUT = "probs"


@dataclass
class IntentModelConfig:
    """Every hyperparameter of one hand's network and of its training (the defaults are HIP's)."""

    past: int = 10
    """Frames the encoder reads (t-9..t), 0.15 s apart."""
    future: int = 7
    """Frames predicted (t+1..t+7)."""
    units: int = 30
    """GRU units of every encoder and decoder layer."""
    layers: int = 2
    """GRU layers of the encoder, and as many of the decoder."""
    dropout: float = 0.1
    """Dropout between stacked GRU layers and before the dense layer, in training."""
    learning_rate: float = 1e-3
    """Adam's step size (the paper names no optimiser; Adam at 1e-3 is the usual default)."""
    batch_size: int = 8
    """Windows per gradient step (HIP Table I: 8)."""
    max_epochs: int = 500
    """Most passes over the training windows (HIP Table I: 500)."""
    patience: int = 20
    """Stop when the validation loss has not improved for this many epochs (the best epoch is kept)."""
    min_epochs: int = 1
    """Epochs always trained before early stopping may stop the run."""

    def __post_init__(self) -> None:
        for name in ("past", "future", "units", "layers", "batch_size", "max_epochs", "patience", "min_epochs"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be above 0, got {self.learning_rate}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> IntentModelConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown model config fields {sorted(unknown)} (known: {sorted(known)})")
        return cls(**d)


class IntentNet(nn.Module):
    """One hand's encoder-decoder. ``forward`` gives probabilities, ``logits`` what the loss reads."""

    def __init__(self, config: IntentModelConfig) -> None:
        super().__init__()
        self.config = config
        between = config.dropout if config.layers > 1 else 0.0
        self.encoder = nn.GRU(FEATURES_PER_FRAME, config.units, config.layers, batch_first=True, dropout=between)
        self.decoder = nn.GRU(config.units, config.units, config.layers, batch_first=True, dropout=between)
        self.dropout = nn.Dropout(config.dropout)
        self.dense = nn.Linear(config.units, len(INTENT_AREAS))

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        """(batch, past, 12) normalised features -> (batch, future, 5) logits."""
        encoded, state = self.encoder(x)
        repeated = encoded[:, -1:, :].expand(-1, self.config.future, -1)
        decoded, _ = self.decoder(repeated, state)
        return self.dense(self.dropout(decoded))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.logits(x), dim=-1)


def save_checkpoint(net: IntentNet, path: str | Path) -> None:
    torch.save({"config": net.config.to_dict(), "state_dict": net.state_dict()}, path)


def load_checkpoint(path: str | Path) -> IntentNet:
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    net = IntentNet(IntentModelConfig.from_dict(ckpt["config"]))
    net.load_state_dict(ckpt["state_dict"])
    return net.eval()


# --------------------------------------------------------------------------------------------------
# ONNX, written as protobuf wire format by ``common.onnx_proto``.


def _gru_onnx_weights(gru: nn.GRU, layer: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PyTorch's layer weights as ONNX GRU's W, R, B: gates reordered from (r, z, n) to (z, r, h)."""

    def gates(t: torch.Tensor) -> np.ndarray:
        r, z, n = t.detach().cpu().numpy().astype(np.float32).reshape(3, gru.hidden_size, *t.shape[1:])
        return np.concatenate([z, r, n], axis=0)

    w = gates(getattr(gru, f"weight_ih_l{layer}"))[None]
    r = gates(getattr(gru, f"weight_hh_l{layer}"))[None]
    b = np.concatenate([gates(getattr(gru, f"bias_ih_l{layer}")), gates(getattr(gru, f"bias_hh_l{layer}"))])[None]
    return w, r, b


def onnx_bytes(net: IntentNet, doc: str = "") -> bytes:
    """The serialised ONNX model of ``net`` (inference mode): input ``x`` (batch, past, 12) float32,
    output ``probs`` (batch, future, 5) float32, rows summing to 1; the batch axis is dynamic."""
    cfg = net.config
    inits: list[bytes] = []
    nodes: list[bytes] = []

    def init(name: str, array: np.ndarray) -> str:
        inits.append(pb.tensor(name, array))
        return name

    squeeze_axis = init("squeeze_axis", np.array([1], dtype=np.int64))
    nodes.append(pb.node("Transpose", [ONNX_INPUT], ["x_time_major"], "to_time_major", perm=[1, 0, 2]))

    def gru_stack(prefix: str, gru: nn.GRU, sequence: str, initial: list[str] | None) -> tuple[str, list[str]]:
        finals = []
        for layer in range(cfg.layers):
            w, r, b = _gru_onnx_weights(gru, layer)
            names = [init(f"{prefix}{layer}_W", w), init(f"{prefix}{layer}_R", r), init(f"{prefix}{layer}_B", b)]
            extra = ["", initial[layer]] if initial else []
            y, y_h = f"{prefix}{layer}_Y", f"{prefix}{layer}_Y_h"
            nodes.append(pb.node("GRU", [sequence, *names, *extra], [y, y_h], f"{prefix}{layer}",
                                  hidden_size=cfg.units, linear_before_reset=1))
            sequence = f"{prefix}{layer}_out"
            nodes.append(pb.node("Squeeze", [y, squeeze_axis], [sequence], f"{prefix}{layer}_squeeze"))
            finals.append(y_h)
        return sequence, finals

    _, encoder_states = gru_stack("encoder", net.encoder, "x_time_major", None)
    # The encoder's last output is its top layer's final state, (1, batch, units): repeated ``future`` times.
    repeat_shape = init("repeat_shape", np.array([cfg.future, 1, 1], dtype=np.int64))
    nodes.append(pb.node("Expand", [encoder_states[-1], repeat_shape], ["decoder_in"], "repeat_encoder_output"))
    decoded, _ = gru_stack("decoder", net.decoder, "decoder_in", encoder_states)
    nodes.append(pb.node("Transpose", [decoded], ["decoded_batch_major"], "to_batch_major", perm=[1, 0, 2]))
    kernel = init("dense_W", net.dense.weight.detach().cpu().numpy().astype(np.float32).T)
    bias = init("dense_b", net.dense.bias.detach().cpu().numpy().astype(np.float32))
    nodes.append(pb.node("MatMul", ["decoded_batch_major", kernel], ["dense_mm"], "dense_matmul"))
    nodes.append(pb.node("Add", ["dense_mm", bias], ["logits"], "dense_bias"))
    nodes.append(pb.node("Softmax", ["logits"], [ONNX_OUTPUT], "softmax", axis=-1))

    inputs = [pb.value_info(ONNX_INPUT, ["batch", cfg.past, FEATURES_PER_FRAME])]
    outputs = [pb.value_info(ONNX_OUTPUT, ["batch", cfg.future, len(INTENT_AREAS)])]
    return pb.model(nodes, inits, inputs, outputs, graph_name="hip_intent", model_version="hip-intent/1", doc=doc)


def export_onnx(net: IntentNet, path: str | Path, doc: str = "") -> Path:
    """Write ``onnx_bytes(net)`` to ``path``; returns the path."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(onnx_bytes(net, doc))
    return p


__all__ = [
    "FEATURES_PER_FRAME", "IntentModelConfig", "IntentNet", "ONNX_INPUT", "ONNX_OPSET", "ONNX_OUTPUT",
    "export_onnx", "load_checkpoint", "onnx_bytes", "save_checkpoint",
]
