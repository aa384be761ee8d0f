"""The ``mtpgo`` command table: every subcommand registers, and a named one imports only its module."""

from __future__ import annotations

import subprocess
import sys

import pytest

from mtpgo.cli import SUBCOMMANDS, build_parser


def test_every_subcommand_registers() -> None:
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    assert set(SUBCOMMANDS) <= set(action.choices)  # type: ignore[arg-type]


@pytest.mark.parametrize("command", ["data", "serve"])
def test_a_named_subcommand_does_not_load_torch_while_parsing(command: str) -> None:
    code = (
        "import sys\n"
        "from mtpgo.cli import build_parser\n"
        f"parser = build_parser(['-v', {command!r}])\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
        "action = next(a for a in parser._actions if a.dest == 'command')\n"
        "print(sorted(action.choices))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str([command])


def test_help_shows_valued_defaults_but_not_switches_or_none() -> None:
    parser = build_parser(["data"])
    sub = next(a for a in parser._actions if a.dest == "command").choices["data"]  # type: ignore[index]
    synth = next(a for a in sub._actions if isinstance(a.choices, dict)).choices["synth"]
    text = synth.format_help()
    assert "(default: 4)" in text  # --recordings, from argparse's own default
    assert "(default 4)" not in text  # no second copy in the help string
    assert "(default: None)" not in text and "(default: False)" not in text
