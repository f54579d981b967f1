"""The ``hrcell intent`` commands: argv in; a dataset, a trained model, an evaluation or a search out.

``add_parser(subparsers)`` registers ``intent`` and its verbs on the ``hrcell`` parser; each verb's
options (``add_arguments``) and runner (``run``) live in its own module, imported only when that verb
is parsed (training imports torch; no other ``hrcell`` command should pay for that).
``python -m services.intent.cli intent VERB ...`` runs them without ``hrcell``.
"""

from __future__ import annotations

import argparse
from typing import Any

from common.verbs import add_verb_group, run_group

VERBS: dict[str, tuple[str, str]] = {
    "dataset": ("services.intent.dataset", "generate the intent dataset from simulated participants (.npz)"),
    "convert": ("services.intent.convert", "turn a recording's skeleton stream into an intent dataset (.npz)"),
    "train": ("services.intent.train", "train both hands' networks, export ONNX, normalisers and model.json"),
    "eval": ("services.intent.evaluate", "the model against two baselines on held-out participants"),
    "search": ("services.intent.search", "a small hyperparameter search ranked on the validation participants"),
}
"""verb -> (module with ``add_arguments(parser)`` and ``run(args) -> int``, help)."""
_ARGUMENT_FUNCTIONS = ("add_arguments", "add_convert_arguments")
_RUN_FUNCTIONS = ("run", "run_convert")


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``intent`` with its verbs on ``subparsers`` (from ``ArgumentParser.add_subparsers``).

    A verb whose module does not exist is left out. The chosen verb's runner is ``args.func``.
    """
    return add_verb_group(subparsers, "intent", "human intent prediction: dataset, convert, train, eval, search", VERBS,
                          argument_functions=_ARGUMENT_FUNCTIONS, run_functions=_RUN_FUNCTIONS)


def main(argv: list[str] | None = None) -> int:
    return run_group(add_parser, "python -m services.intent.cli", argv)


if __name__ == "__main__":
    raise SystemExit(main())
