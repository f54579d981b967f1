"""``hrcell perception train``: rendered scenes (``hrcell perception dataset``: a training and a validation
file) in; the learned detector's model folder out (``model.onnx`` and ``model.json``, with the command
and seed that made it), and the best epoch's checkpoint.

Training (``train``): each epoch, every training scene gives one crop of ``crop_px`` (width, height;
multiples of 4), centred near one of its objects in view (``object_crop_probability``; the class is
drawn first among those in view, so that a scene's one sole or box is as likely as its many apples) or anywhere,
mirrored left to right with even odds, its colour scaled and shifted per channel by up to
``colour_gain`` and ``colour_shift`` (the lights of other scenes); Adam with a cosine-decayed step.
After each epoch the whole detector (network, decoding, 3D centroid) runs on the full validation
frames and is scored as ``hrcell perception eval`` scores (``evaluate.match_scene``); the epoch with
the best F1 (then the lowest validation loss) is kept and exported. Torch runs on ``--threads``
threads (default 1), seeded by ``--seed``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from services.perception.learned import (
    DEFAULT_MODEL_DIR, META_FILE, ONNX_FILE, STRIDE, InputNormalisation, LearnedConfig, ModelMeta, height_above_bench,
    network_input, objects_from_outputs,
)
from services.perception.scenes import SceneSet, load_scenes

DEFAULT_TRAIN, DEFAULT_VAL = Path("data/perception/train.npz"), Path("data/perception/val.npz")
DEFAULT_CHECKPOINTS = Path("data/perception/checkpoints")


@dataclass
class TrainConfig:
    """Every setting of a training run (the network's shape is ``net.NetConfig``)."""

    epochs: int = 30
    batch_size: int = 32
    learning_rate: float = 3e-3
    """Adam's first step size, decayed along a cosine to 2% of it by the last epoch."""
    weight_decay: float = 1e-5
    crop_px: tuple[int, int] = (128, 96)
    """Width and height of a training crop, px (multiples of 4)."""
    object_crop_probability: float = 0.8
    """Chance that a crop is centred near an object in view (else anywhere in the frame): an object of a
    class drawn among those in view, then one of that class."""
    colour_gain: float = 0.3
    """Each colour channel of a crop is scaled by 1 +- up to this."""
    colour_shift: float = 0.06
    """And shifted by up to this (colours in [0, 1])."""
    size_weight: float = 0.1
    """Weight of the box size's L1 loss (cells) against the heatmap's focal loss."""
    min_pixels: int = 5
    """Objects with fewer pixels in view are not taught (``evaluate.VISIBLE_MIN_PX``)."""

    def __post_init__(self) -> None:
        self.crop_px = tuple(int(v) for v in self.crop_px)  # type: ignore[assignment]
        if self.epochs < 1 or self.batch_size < 1 or self.min_pixels < 1:
            raise ValueError("epochs, batch_size and min_pixels must be at least 1")
        if not (self.learning_rate > 0 and self.weight_decay >= 0 and self.colour_gain >= 0 and self.colour_shift >= 0):
            raise ValueError("learning_rate must be above 0; weight_decay, colour_gain and colour_shift at least 0")
        if len(self.crop_px) != 2 or any(v < STRIDE or v % STRIDE for v in self.crop_px):
            raise ValueError(f"crop_px must be (width, height), multiples of {STRIDE}, got {self.crop_px}")
        if not 0 <= self.object_crop_probability <= 1:
            raise ValueError(f"object_crop_probability must be in [0, 1], got {self.object_crop_probability}")


@dataclass
class Prepared:
    """A scene set as the network sees it: inputs (N, 5, H, W) float16 and targets at 1/4 resolution."""

    inputs: np.ndarray
    heat: np.ndarray
    weight: np.ndarray
    box: np.ndarray
    at: np.ndarray


def prepare(scenes: SceneSet, norm: InputNormalisation, min_pixels: int) -> Prepared:
    """Inputs (``learned.network_input``) and targets (``net.targets``) of every scene."""
    from common.layout import layout as layout_by_name
    from services.perception.net import targets

    table = layout_by_name(scenes.meta["layout"]).table_height_m
    n, h, w = scenes.depth_mm.shape
    cells = (-(-h // STRIDE), -(-w // STRIDE))
    n_classes = len(scenes.classes)
    inputs = np.empty((n, 5, h, w), np.float16)
    heat = np.empty((n, n_classes, *cells), np.float16)
    weight = np.empty((n, n_classes, *cells), bool)
    box = np.empty((n, 4, *cells), np.float32)
    at = np.empty((n, *cells), bool)
    for i in range(n):
        height, _, valid = height_above_bench(scenes.depth_mm[i], scenes.info(i), table)
        inputs[i] = network_input(scenes.rgb[i], height, valid, norm)
        o = scenes.objects_of(i)
        heat[i], weight[i], box[i], at[i] = targets(scenes.object_pixels[o], scenes.object_class[o], scenes.object_box_px[o],
                                                    scenes.object_centre_px[o], n_classes, cells, min_pixels)  # fmt: skip
    return Prepared(inputs, heat, weight, box, at)


def crop_origins(scenes: SceneSet, cfg: TrainConfig, rng: np.random.Generator) -> np.ndarray:
    """(N, 2) top-left pixel (u, v) of one crop per scene, multiples of ``STRIDE``, inside the frame."""
    n, h, w = scenes.depth_mm.shape
    cw, ch = cfg.crop_px
    out = np.empty((n, 2), np.int64)
    for i in range(n):
        o = scenes.objects_of(i)
        o = o[scenes.object_pixels[o] >= cfg.min_pixels]
        if len(o) and rng.random() < cfg.object_crop_probability:
            present = np.unique(scenes.object_class[o])
            o = o[scenes.object_class[o] == present[int(rng.integers(len(present)))]]
            cu, cv = scenes.object_centre_px[o[int(rng.integers(len(o)))]]
            u = cu - cw / 2 + rng.uniform(-0.4, 0.4) * cw
            v = cv - ch / 2 + rng.uniform(-0.4, 0.4) * ch
        else:
            u, v = rng.uniform(0, w - cw), rng.uniform(0, h - ch)
        out[i] = (int(np.clip(u, 0, w - cw)) // STRIDE * STRIDE, int(np.clip(v, 0, h - ch)) // STRIDE * STRIDE)
    return out


def training_batch(data: Prepared, scenes: np.ndarray, origins: np.ndarray, cfg: TrainConfig, norm: InputNormalisation,
                   rng: np.random.Generator) -> tuple[Any, ...]:
    """The crops at ``origins`` (one per scene of ``scenes``) as torch tensors (input, heatmap, weight,
    box, where the box applies), each mirrored left to right with even odds (a mirrored cell's offset
    across is 1 minus its own) and its colour scaled and shifted."""
    import torch

    cw, ch = cfg.crop_px
    gw, gh = cw // STRIDE, ch // STRIDE
    cells = [(i, v // STRIDE, u // STRIDE) for i, (u, v) in zip(scenes, origins, strict=True)]
    x = np.stack([data.inputs[i, :, v:v + ch, u:u + cw] for i, (u, v) in zip(scenes, origins, strict=True)]).astype(np.float32)
    heat = np.stack([data.heat[i, :, a:a + gh, b:b + gw] for i, a, b in cells]).astype(np.float32)
    weight = np.stack([data.weight[i, :, a:a + gh, b:b + gw] for i, a, b in cells])
    box = np.stack([data.box[i, :, a:a + gh, b:b + gw] for i, a, b in cells])
    at = np.stack([data.at[i, a:a + gh, b:b + gw] for i, a, b in cells])
    flip = rng.random(len(scenes)) < 0.5
    x[flip], heat[flip], weight[flip], box[flip], at[flip] = (a[flip][..., ::-1] for a in (x, heat, weight, box, at))
    box[flip, 0] = np.where(at[flip], 1.0 - box[flip, 0], 0.0)
    xt = torch.from_numpy(x)
    gain = 1 + torch.from_numpy(rng.uniform(-cfg.colour_gain, cfg.colour_gain, (len(scenes), 3, 1, 1)).astype(np.float32))
    shift = torch.from_numpy(rng.uniform(-cfg.colour_shift, cfg.colour_shift, (len(scenes), 3, 1, 1)).astype(np.float32))
    colour = xt[:, :3] * norm.rgb_std + norm.rgb_mean
    xt[:, :3] = ((colour * gain + shift).clamp(0, 1) - norm.rgb_mean) / norm.rgb_std
    return xt, torch.from_numpy(heat), torch.from_numpy(weight), torch.from_numpy(box), torch.from_numpy(at)


def validate(net: Any, scenes: SceneSet, data: Prepared, classes: list[Any], detector: LearnedConfig,
             cfg: TrainConfig, min_confidence: float) -> dict[str, Any]:
    """The validation loss and the detector's scores (``evaluate``'s rule) on the full frames."""
    import torch

    from common.layout import layout as layout_by_name
    from services.perception.evaluate import Tally, match_scene
    from services.perception.net import loss

    table = layout_by_name(scenes.meta["layout"]).table_height_m
    names = [c.name for c in classes]
    tally, losses = Tally(), []
    net.eval()
    with torch.no_grad():
        for s in range(0, len(scenes), 16):
            idx = slice(s, min(s + 16, len(scenes)))
            logits, box = net.raw(torch.from_numpy(data.inputs[idx].astype(np.float32)))
            part = loss(logits, box, torch.from_numpy(data.heat[idx].astype(np.float32)), torch.from_numpy(data.weight[idx]),
                        torch.from_numpy(data.box[idx]), torch.from_numpy(data.at[idx]), cfg.size_weight)  # fmt: skip
            losses.append(float(part.total) * (idx.stop - idx.start))
            heat = torch.sigmoid(logits).numpy()
            for k, i in enumerate(range(idx.start, idx.stop)):
                info = scenes.info(i)
                height, world, valid = height_above_bench(scenes.depth_mm[i], info, table)
                eye = np.asarray(info.camera_to_parent.position_m, float)
                found = [o for o in objects_from_outputs(heat[k], box[k].numpy(), classes, world, valid, height, eye, detector)
                         if o.confidence >= min_confidence]  # fmt: skip
                o = scenes.objects_of(i)
                tally.add(match_scene(found, names, scenes.object_centre_m[o], scenes.object_class[o], scenes.object_pixels[o]))
    return {"loss": sum(losses) / len(scenes), **tally.summary()}


def train(train_scenes: SceneSet, val_scenes: SceneSet, cfg: TrainConfig, *, seed: int = 0, net_config: Any = None,
          checkpoint: Path | None = None, log: Any = None, norm: InputNormalisation | None = None) -> tuple[Any, dict[str, Any]]:
    """Train a ``net.DetectorNet`` on ``train_scenes``, choosing the epoch on ``val_scenes``; returns the
    best epoch's network and the run's history and scores. ``checkpoint``: where the best epoch is saved."""
    import torch

    from services.perception.config import Config
    from services.perception.net import DetectorNet, NetConfig, loss, save_checkpoint

    if [c.name for c in train_scenes.classes] != [c.name for c in val_scenes.classes]:
        raise ValueError(f"training classes {train_scenes.meta['classes']} and validation classes "
                         f"{val_scenes.meta['classes']} differ")  # fmt: skip
    h, w = train_scenes.depth_mm.shape[1:]
    if cfg.crop_px[0] > w or cfg.crop_px[1] > h:
        raise ValueError(f"crop_px {cfg.crop_px} is larger than the frames ({w} x {h})")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    norm = norm or InputNormalisation()
    classes = train_scenes.classes
    t0 = time.perf_counter()
    data, val = prepare(train_scenes, norm, cfg.min_pixels), prepare(val_scenes, norm, cfg.min_pixels)
    prepare_s = time.perf_counter() - t0
    net = DetectorNet(len(classes), net_config or NetConfig())
    opt = torch.optim.Adam(net.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
    steps = cfg.epochs * -(-len(train_scenes) // cfg.batch_size)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps, eta_min=cfg.learning_rate * 0.02)
    detector = LearnedConfig()
    min_confidence = Config().min_confidence
    history: list[dict[str, Any]] = []
    best: dict[str, Any] | None = None
    best_state: dict[str, Any] | None = None
    for epoch in range(1, cfg.epochs + 1):
        te = time.perf_counter()
        net.train()
        origins = crop_origins(train_scenes, cfg, rng)
        order = rng.permutation(len(train_scenes))
        sums = np.zeros(4)
        for s in range(0, len(order), cfg.batch_size):
            idx = order[s:s + cfg.batch_size]
            xt, heat, weight, box, at = training_batch(data, idx, origins[idx], cfg, norm, rng)
            logits, pred_box = net.raw(xt)
            part = loss(logits, pred_box, heat, weight, box, at, cfg.size_weight)
            opt.zero_grad()
            part.total.backward()
            opt.step()
            schedule.step()
            sums += np.array([float(part.total.detach()), part.heatmap, part.offset, part.size]) * len(idx)
        train_loss = sums / len(order)
        scores = validate(net, val_scenes, val, classes, detector, cfg, min_confidence)
        row = {"epoch": epoch, "train_loss": float(train_loss[0]), "train_heatmap": float(train_loss[1]),
               "train_offset": float(train_loss[2]), "train_size": float(train_loss[3]), "val_loss": scores["loss"],
               "val_precision": scores["precision"], "val_recall": scores["recall"], "val_f1": scores["f1"],
               "val_error_median_m": scores["centroid_error_m"]["median"], "seconds": time.perf_counter() - te}  # fmt: skip
        history.append(row)
        improved = best is None or (row["val_f1"], -row["val_loss"]) > (best["val_f1"], -best["val_loss"])
        if improved:
            best = row
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            if checkpoint is not None:
                checkpoint.parent.mkdir(parents=True, exist_ok=True)
                save_checkpoint(net, checkpoint, {"epoch": epoch, "seed": seed})
        if log is not None:
            log(row, improved)
    assert best is not None and best_state is not None
    net.load_state_dict(best_state)
    net.eval()
    return net, {"history": history, "best": best, "prepare_s": prepare_s, "seconds": time.perf_counter() - t0}


def write_model(net: Any, folder: Path, classes: list[Any], norm: InputNormalisation, training: dict[str, Any]) -> Path:
    """The model folder: ``model.onnx`` and ``model.json``."""
    from services.perception.net import export_onnx

    folder.mkdir(parents=True, exist_ok=True)
    export_onnx(net, folder / ONNX_FILE, doc=f"hrcell perception detector: {', '.join(c.name for c in classes)}")
    meta = ModelMeta(classes=list(classes), normalisation=norm, training=training)
    (folder / META_FILE).write_text(json.dumps(meta.to_dict(), indent=2) + "\n")
    return folder


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hrcell perception train``."""
    d = TrainConfig()
    parser.add_argument("--train", default=str(DEFAULT_TRAIN), metavar="PATH", help="training scenes (default: %(default)s)")
    parser.add_argument("--val", default=str(DEFAULT_VAL), metavar="PATH", help="validation scenes (default: %(default)s)")
    parser.add_argument("--out", default=str(DEFAULT_MODEL_DIR), metavar="DIR", help="the model folder (default: the shipped one)")
    parser.add_argument("--checkpoints", default=str(DEFAULT_CHECKPOINTS), metavar="DIR", help="where best.pt goes")
    parser.add_argument("--seed", type=int, default=0, help="seeds torch's initialisation and the crops' draws")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default %(default)s)")
    parser.add_argument("--epochs", type=int, default=d.epochs)
    parser.add_argument("--batch-size", type=int, default=d.batch_size)
    parser.add_argument("--learning-rate", type=float, default=d.learning_rate)
    parser.add_argument("--stem", type=int, default=None, help="channels of the first convolution (default 16)")
    parser.add_argument("--width", type=int, default=None, help="channels of the others (default 32)")


def run(args: argparse.Namespace) -> int:
    """``hrcell perception train``: load the scenes, train with progress, export the best epoch."""
    import torch

    from common.verbs import command_line
    from services.perception.net import NetConfig

    if args.threads < 1:
        print("--threads must be at least 1", file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    try:
        cfg = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, learning_rate=args.learning_rate)
        defaults = NetConfig()
        net_config = NetConfig(stem=args.stem or defaults.stem, width=args.width or defaults.width)
        train_scenes, val_scenes = load_scenes(args.train), load_scenes(args.val)
    except (OSError, ValueError, KeyError) as exc:
        print(f"cannot train: {exc}", file=sys.stderr)
        return 2
    for name, s in (("--train", train_scenes), ("--val", val_scenes)):
        print(f"{name}: {len(s)} {s.meta['split']} scenes (seed {s.meta['seed']}), {int((s.object_pixels >= cfg.min_pixels).sum())} "
              f"objects in view", file=sys.stderr, flush=True)  # fmt: skip
    if train_scenes.meta["split"] == "heldout" or val_scenes.meta["split"] == "heldout":
        print("the heldout split is for the report only: train on train, validate on val", file=sys.stderr)
        return 2

    def log(row: dict[str, Any], improved: bool) -> None:
        print(f"epoch {row['epoch']:3d}/{cfg.epochs}: train loss {row['train_loss']:.3f}  val loss {row['val_loss']:.3f}  "
              f"precision {_pct(row['val_precision'])}  recall {_pct(row['val_recall'])}  median error "
              f"{_mm(row['val_error_median_m'])}  {row['seconds']:.0f} s{'  best' if improved else ''}", file=sys.stderr, flush=True)  # fmt: skip

    checkpoint = Path(args.checkpoints) / "best.pt"
    norm = InputNormalisation()
    print(f"preparing the inputs and targets; then {cfg.epochs} epochs on {args.threads} thread(s)", file=sys.stderr, flush=True)
    try:
        net, result = train(train_scenes, val_scenes, cfg, seed=args.seed, net_config=net_config, checkpoint=checkpoint,
                            log=log, norm=norm)
    except ValueError as exc:
        print(f"cannot train: {exc}", file=sys.stderr)
        return 2
    training = {
        "command": command_line(), "seed": args.seed, "threads": args.threads, "torch": torch.__version__,
        "train_data": {"path": args.train, **{k: train_scenes.meta[k] for k in ("split", "seed", "start", "count")}},
        "val_data": {"path": args.val, **{k: val_scenes.meta[k] for k in ("split", "seed", "start", "count")}},
        "config": asdict(cfg), "net": net_config.to_dict(), "parameters": int(sum(p.numel() for p in net.parameters())),
        "weight_bytes": net.weight_bytes(), "best": result["best"], "epochs_run": len(result["history"]),
        "history": result["history"], "seconds": result["seconds"],
    }  # fmt: skip
    folder = write_model(net, Path(args.out), train_scenes.classes, norm, training)
    b = result["best"]
    print(f"best epoch {b['epoch']}: val precision {_pct(b['val_precision'])}, recall {_pct(b['val_recall'])}, median "
          f"error {_mm(b['val_error_median_m'])}; wrote {folder / ONNX_FILE} ({(folder / ONNX_FILE).stat().st_size // 1024} kB) "
          f"and {folder / META_FILE} in {result['seconds']:.0f} s")  # fmt: skip
    return 0


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f}%"


def _mm(v: float | None) -> str:
    return "-" if v is None else f"{1000 * v:.1f} mm"
