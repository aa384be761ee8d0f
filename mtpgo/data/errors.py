"""The error raised for malformed recordings."""

from __future__ import annotations

from pathlib import Path

__all__ = ["DataFormatError"]


class DataFormatError(ValueError):
    """A recording file that does not follow the highD/rounD layout.

    The message names the file and, where they apply, the column and the CSV line (1-based, the header
    being line 1), so that a user can open the file at the offending place.

    Args:
        path: the offending file.
        problem: what is wrong, in words.
        column: the offending column, if any.
        line: the 1-based CSV line number, if any.
    """

    def __init__(self, path: Path | str, problem: str, *, column: str | None = None, line: int | None = None):
        self.path = Path(path)
        self.column = column
        self.line = line
        self.problem = problem
        where = [str(self.path)]
        if column is not None:
            where.append(f"column {column!r}")
        if line is not None:
            where.append(f"line {line}")
        super().__init__(f"{', '.join(where)}: {problem}")
