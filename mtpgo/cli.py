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

# subcommand name -> module with `register(subparsers: argparse._SubParsersAction) -> None`
SUBCOMMANDS: dict[str, str] = {
    "data": "mtpgo.data.cli",
    "serve": "mtpgo.service.cli",
    "train": "mtpgo.training.cli",
    "evaluate": "mtpgo.training.cli",
    "reproduce": "mtpgo.training.cli",
    "plot": "mtpgo.viz.cli",
}


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with every registered subcommand."""
    parser = argparse.ArgumentParser(prog="mtpgo", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    for module_name in SUBCOMMANDS.values():
        importlib.import_module(module_name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: parse ``argv`` and run the chosen subcommand's ``func(args) -> int``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
