"""Command groups of ``hrcell`` whose verbs live in their own modules (``hrcell intent train``,
``hrcell perception eval``): a group name and a table of verbs in; argparse subparsers out.

Each verb's module has an options function (``add_arguments(parser)``) and a runner (``run(args) ->
int``); it is imported only when that verb is parsed or its help shown, so that ``hrcell`` starts
without importing torch or SAPIEN for commands that need neither.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import shlex
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

ARGUMENT_FUNCTIONS = ("add_arguments",)
RUN_FUNCTIONS = ("run",)


def _find(module: Any, names: tuple[str, ...]) -> Any:
    for name in names:
        if hasattr(module, name):
            return getattr(module, name)
    raise AttributeError(f"{module.__name__} has none of {names}")


class LazyVerbParser(argparse.ArgumentParser):
    """A verb's parser that imports its module and adds its options only when the verb is parsed or its
    help shown; the module's first function named in ``argument_functions`` adds the options, the first
    in ``run_functions`` becomes ``args.func``."""

    def __init__(self, *args: Any, module_name: str, argument_functions: tuple[str, ...] = ARGUMENT_FUNCTIONS,
                 run_functions: tuple[str, ...] = RUN_FUNCTIONS, **kwargs: Any) -> None:
        super().__init__(*args, formatter_class=argparse.RawDescriptionHelpFormatter, **kwargs)
        self._module_name = module_name
        self._functions = (argument_functions, run_functions)
        self._loaded = False

    def _load(self) -> None:
        if self._loaded:
            return
        self._loaded = True
        module = importlib.import_module(self._module_name)
        self.description = (module.__doc__ or "").strip() or None
        _find(module, self._functions[0])(self)
        self.set_defaults(func=_find(module, self._functions[1]))

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:
        self._load()
        return super().parse_known_args(args, namespace)

    def format_help(self) -> str:
        self._load()
        return super().format_help()


def add_verb_group(subparsers: Any, name: str, help_text: str, verbs: dict[str, tuple[str, str]], *,
                   argument_functions: tuple[str, ...] = ARGUMENT_FUNCTIONS,
                   run_functions: tuple[str, ...] = RUN_FUNCTIONS) -> argparse.ArgumentParser:
    """Register the group ``name`` with its ``verbs`` (verb -> (module, help)) on ``subparsers`` (from
    ``ArgumentParser.add_subparsers``). A verb whose module does not exist is left out; the chosen verb's
    runner is ``args.func``, the verb itself ``args.<name>_command``."""
    group = subparsers.add_parser(name, help=help_text)
    sub = group.add_subparsers(dest=f"{name}_command", required=True, metavar="VERB", parser_class=LazyVerbParser)
    for verb, (module_name, verb_help) in verbs.items():
        if importlib.util.find_spec(module_name) is not None:
            sub.add_parser(verb, help=verb_help, module_name=module_name, argument_functions=argument_functions,
                           run_functions=run_functions)  # fmt: skip
    return group


def run_group(add_parser: Callable[[Any], Any], prog: str, argv: list[str] | None = None) -> int:
    """Parse ``argv`` (default: this process's) with a parser holding the one group ``add_parser``
    registers, and run the chosen verb (``python -m services.<name>.cli <name> VERB ...``)."""
    p = argparse.ArgumentParser(prog=prog)
    add_parser(p.add_subparsers(dest="command", required=True, metavar="COMMAND"))
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    return int(args.func(args) or 0)


def command_line(module: str = "") -> str:
    """This process's command line as it was typed: ``hrcell ...`` (also for ``python -m common.cli ...``,
    which is what the ``hrcell`` script runs), or ``python -m MODULE ...`` when it runs as ``module``
    (dotted name of its ``cli`` module)."""
    parts = Path(sys.argv[0]).with_suffix("").parts
    if parts[-2:] == ("common", "cli"):
        head = ["hrcell"]
    elif module and parts[-len(module.split(".")):] == tuple(module.split(".")):
        head = ["python", "-m", module]
    else:
        head = [Path(sys.argv[0]).name]
    return shlex.join([*head, *sys.argv[1:]])
