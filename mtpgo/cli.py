"""The ``mtpgo`` console script.

Each subcommand lives in its own module exposing ``register(subparsers)``; this table is the only place
that lists them.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence
from typing import Any

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"

# subcommand name -> module with `register(subparsers: argparse._SubParsersAction[...]) -> None`
SUBCOMMANDS: dict[str, str] = {
    "data": "mtpgo.data.cli",
    "serve": "mtpgo.service.cli",
    "train": "mtpgo.training.cli",
    "evaluate": "mtpgo.training.cli",
    "reproduce": "mtpgo.training.cli",
    "calibrate": "mtpgo.training.calibrate",
    "plot": "mtpgo.viz.cli",
}


class _DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Help that shows a flag's default where it says something (not for on/off switches or None)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default in (None, False, argparse.SUPPRESS) or isinstance(action.default, bool):
            return action.help
        return super()._get_help_string(action)


class _Parser(argparse.ArgumentParser):
    """A parser whose help shows the flags' defaults; its subcommands' parsers are of this class too."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _DefaultsFormatter)
        super().__init__(*args, **kwargs)


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """Build the top-level parser.

    Args:
        argv: the command line about to be parsed: when it names a subcommand, only that subcommand's
            module is imported (``mtpgo data ...`` never loads torch, ``mtpgo serve`` loads it only after
            setting its threading environment); ``None`` or no subcommand registers every one.
    """
    parser = _Parser(prog="mtpgo", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    chosen = next((arg for arg in argv or () if arg in SUBCOMMANDS), None)
    modules = [SUBCOMMANDS[chosen]] if chosen else list(dict.fromkeys(SUBCOMMANDS.values()))
    for module_name in modules:
        importlib.import_module(module_name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: parse ``argv`` and run the chosen subcommand's ``func(args) -> int``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format=LOG_FORMAT,
    )
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
