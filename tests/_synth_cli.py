"""Shared helpers of the ``mtpgo data synth`` tests: run the subcommand in-process, read a tree back."""

from __future__ import annotations

import argparse
from pathlib import Path

from mtpgo.data.synth.cli import register_synth

__all__ = ["run_synth", "tree_bytes"]


def run_synth(argv: list[str]) -> int:
    """Exit code of ``mtpgo data synth ARGV`` run in this process."""
    parser = argparse.ArgumentParser(prog="mtpgo data")
    register_synth(parser.add_subparsers(dest="data_command", required=True))
    args = parser.parse_args(["synth", *argv])
    return int(args.func(args))


def tree_bytes(out: Path) -> dict[str, bytes]:
    """Every file under ``out``, by its relative path, with its bytes."""
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
