"""The ``hrcell perception`` commands: argv in; rendered scenes, a trained detector or an evaluation out.

``add_parser(subparsers)`` registers ``perception`` and its verbs on the ``hrcell`` parser; each verb's
options (``add_arguments``) and runner (``run``) live in its own module, imported only when that verb
is parsed (rendering imports SAPIEN, training torch). ``python -m services.perception.cli perception
VERB ...`` runs them without ``hrcell``.
"""

from __future__ import annotations

import argparse
from typing import Any

from common.verbs import add_verb_group, run_group

VERBS: dict[str, tuple[str, str]] = {
    "dataset": ("services.perception.scenes", "render randomised twin scenes labelled from the segmentation (.npz)"),
    "train": ("services.perception.train", "train the learned detector, export ONNX and model.json"),
    "eval": ("services.perception.evaluate", "precision, recall and 3D centroid error of the detectors on held-out scenes"),
}
"""verb -> (module with ``add_arguments(parser)`` and ``run(args) -> int``, help)."""


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``perception`` with its verbs on ``subparsers`` (from ``ArgumentParser.add_subparsers``)."""
    return add_verb_group(subparsers, "perception", "object detectors: dataset, train, eval", VERBS)


def main(argv: list[str] | None = None) -> int:
    return run_group(add_parser, "python -m services.perception.cli", argv)


if __name__ == "__main__":
    raise SystemExit(main())
