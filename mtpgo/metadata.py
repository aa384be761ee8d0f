"""Metadata hygiene: what a checkpoint or sidecar may say about the machine that wrote it.

Training records its data and run folders as given, often absolute paths of the training machine
(``<somewhere>/data_cache/standard/cache``). Nothing that ships or is served names such a path:
:func:`strip_absolute_paths` keeps the last two parts of every absolute path found in a value.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import PurePosixPath, PureWindowsPath
from typing import Any, Final

__all__ = ["KEPT_PARTS", "strip_absolute_paths", "strip_paths_in_text"]

KEPT_PARTS: Final[int] = 2  # trailing parts of an absolute path that are kept (``standard/cache``)
# an absolute POSIX path (two or more parts) or a Windows drive path, inside free text
_IN_TEXT = re.compile(r"(?<![\w.~:/-])(?:/[^\s'\"/:,;()\[\]]+){2,}/?|[A-Za-z]:\\[^\s'\",;()]+")


def _shorten(path: str) -> str:
    pure = PureWindowsPath(path) if re.match(r"^[A-Za-z]:\\", path) else PurePosixPath(path)
    parts = [p for p in pure.parts[1:] if p]
    return "/".join(parts[-KEPT_PARTS:]) or "."


def _is_absolute(value: str) -> bool:
    return value.startswith("/") or bool(re.match(r"^[A-Za-z]:\\", value))


def strip_paths_in_text(text: str) -> str:
    """``text`` with every absolute path in it shortened to its last :data:`KEPT_PARTS` parts."""
    return _IN_TEXT.sub(lambda m: _shorten(m.group(0)), text)


def strip_absolute_paths(value: Any) -> Any:
    """A copy of plain data (dicts, lists, strings, numbers) with no absolute path in any string.

    A string that is an absolute path becomes its last :data:`KEPT_PARTS` parts (relative); paths
    inside longer strings are shortened the same way. Other values are returned as they are.
    """
    if isinstance(value, str):
        return _shorten(value) if _is_absolute(value) and "\n" not in value else strip_paths_in_text(value)
    if isinstance(value, Mapping):
        return {k: strip_absolute_paths(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strip_absolute_paths(v) for v in value]
    return value
