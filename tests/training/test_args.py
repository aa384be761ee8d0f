"""Flags generated from dataclass fields: types, help from the docstring, absent unless given."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import pytest

from mtpgo.training.args import add_fields, field_docs, given


@dataclass(frozen=True)
class Example:
    """An example.

    Args:
        size: how many, at least one. Longer story here.
        ratio: a fraction (``None``: pick one).
        pair: two numbers
            over two lines.
        on: a switch.
        name: a :data:`mtpgo.scene.DATASETS` key.
    """

    size: int
    ratio: float | None = None
    pair: tuple[float, float] = (1.0, 2.0)
    on: bool = True
    name: str = "round"


@dataclass
class Unsupported:
    """A field without a flag form."""

    items: list[int]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    add_fields(parser, Example, ["size", "ratio", "pair", "on", "name"], choices={"name": ("round", "highd")})
    return parser


def test_docstring_entries_become_the_help() -> None:
    docs = field_docs(Example)
    assert docs["pair"] == "two numbers over two lines."
    text = _parser().format_help()
    assert "how many, at least one" in text and "Longer story" not in text
    assert "mtpgo.scene.DATASETS key (default round)" in text and ":data:" not in text


def test_typed_values_and_only_the_given_ones() -> None:
    args = _parser().parse_args(["--size", "3", "--pair", "0.5", "4", "--no-on", "--name", "highd"])
    names = ["size", "ratio", "pair", "on", "name"]
    assert given(args, names) == {"size": 3, "pair": (0.5, 4.0), "on": False, "name": "highd"}
    assert given(_parser().parse_args([]), names) == {}
    assert Example(**given(args, names)) == Example(3, None, (0.5, 4.0), False, "highd")
    with pytest.raises(SystemExit):
        _parser().parse_args(["--name", "ind"])


def test_unknown_fields_and_types_are_named() -> None:
    with pytest.raises(TypeError, match="Example has no field 'colour'"):
        add_fields(argparse.ArgumentParser(), Example, ["colour"])
    with pytest.raises(TypeError, match=r"Unsupported.items: no flag form"):
        add_fields(argparse.ArgumentParser(), Unsupported, ["items"])
    with pytest.raises(TypeError, match="not a dataclass"):
        add_fields(argparse.ArgumentParser(), int, ["real"])
