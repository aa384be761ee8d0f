"""Command-line flags generated from dataclass fields (``mtpgo train``'s, from TrainConfig and ModelConfig).

Each field ``some_name`` becomes ``--some-name``: its type from the annotation (``int``, ``float``,
``str``, ``bool`` as ``--x/--no-x``, ``X | None``, ``tuple[float, float]`` as two numbers), its help
from the first sentence of the field's entry in the class docstring's ``Args:`` section (or the
caller's), and its default from the dataclass. A flag that is not given is absent from the parsed
namespace (the dataclass default applies), so a namespace can also override a stored config field by
field.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import re
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

__all__ = ["add_fields", "field_docs", "given"]

_ENTRY = re.compile(r"^    (\w+): (.*)$")


def field_docs(cls: type) -> dict[str, str]:
    """Field name -> its text in the Google-style ``Args:`` section of ``cls``'s docstring."""
    out: dict[str, str] = {}
    current: str | None = None
    in_args = False
    for line in (inspect.getdoc(cls) or "").splitlines():
        if line.strip() == "Args:":
            in_args = True
            continue
        if not in_args:
            continue
        if line and not line.startswith(" "):
            break  # the next section
        match = _ENTRY.match(line)
        if match:
            current = match[1]
            out[current] = match[2].strip()
        elif current is not None and line.startswith("        "):
            out[current] += " " + line.strip()
    return out


_ROLE = re.compile(r":\w+:`~?([^`]+)`")  # Sphinx roles such as :data:`x.Y` -> x.Y


def _first_sentence(text: str) -> str:
    plain = _ROLE.sub(r"\1", text).replace("``", "")
    return re.split(r"(?<=\.)\s", plain, maxsplit=1)[0].rstrip(".").replace("%", "%%")


def _unwrap_optional(hint: Any) -> Any:
    """``X`` for ``X | None``, else ``hint`` (an optional field's flag takes an ``X``)."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(hint)) == 2:
            return args[0]
    return hint


def _default_text(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, tuple):
        return " ".join(str(v) for v in value)
    return str(value)


def add_fields(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    names: Iterable[str],
    choices: Mapping[str, Sequence[str]] | None = None,
    helps: Mapping[str, str] | None = None,
) -> None:
    """Add ``--<name>`` for each field ``name`` of the dataclass ``cls`` (see the module docstring).

    Args:
        parser: where the flags go.
        cls: a dataclass.
        names: its fields to expose, in order.
        choices: allowed values per field.
        helps: help texts replacing the docstring's.

    Raises:
        TypeError: ``cls`` is not a dataclass, a name is not its field, or a field's type has no flag form.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    docs = field_docs(cls)
    for name in names:
        if name not in fields:
            raise TypeError(f"{cls.__name__} has no field {name!r}; fields: {', '.join(fields)}")
        field = fields[name]
        default = field.default if field.default is not dataclasses.MISSING else None
        hint = _unwrap_optional(hints[name])
        kwargs: dict[str, Any] = {"dest": name, "default": argparse.SUPPRESS}
        if helps and name in helps:
            text = helps[name]
        else:
            text = _first_sentence(docs.get(name, name.replace("_", " ")))
            if field.default is not dataclasses.MISSING:
                text += f" (default {_default_text(default)})".replace("%", "%%")
        if hint is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif hint in (int, float, str):
            kwargs["type"] = hint
            kwargs["metavar"] = name.upper()
        elif typing.get_origin(hint) is tuple and typing.get_args(hint) == (float, float):
            kwargs.update(type=float, nargs=2, metavar=("U1", "U2"))
        else:
            raise TypeError(f"{cls.__name__}.{name}: no flag form for type {hints[name]!r}")
        if choices and name in choices:
            kwargs["choices"] = list(choices[name])
            kwargs.pop("metavar", None)
        parser.add_argument(f"--{name.replace('_', '-')}", help=text, **kwargs)


def given(args: argparse.Namespace, names: Iterable[str]) -> dict[str, Any]:
    """The fields among ``names`` that were given on the command line (two numbers as a tuple)."""
    out: dict[str, Any] = {}
    for name in names:
        if hasattr(args, name):
            value = getattr(args, name)
            out[name] = tuple(value) if isinstance(value, list) else value
    return out
