"""CSV tables: checked reading, and the writing of one recording's tables.

Every reading problem is a :class:`DataFormatError` naming the file, column and line.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from mtpgo.data.errors import DataFormatError
from mtpgo.data.formats import ColumnType

__all__ = ["check_frames_in_order", "parse_floats", "read_table", "write_recording_tables"]

_HEADER_LINES = 1  # CSV line of data row i (0-based) is i + 2


def _line(row: int) -> int:
    return int(row) + _HEADER_LINES + 1


def read_table(path: Path, required: Mapping[str, ColumnType]) -> pd.DataFrame:
    """Read a CSV file and check that the ``required`` columns exist and hold values of their type.

    Extra columns are kept untouched. ``int`` columns come back as int64, ``float`` as float64, ``str``
    and ``floats`` (``;``-joined numbers, parse with :func:`parse_floats`) as Python strings.

    Raises:
        DataFormatError: the file is missing or has no data rows, a column is missing, or a value is
            empty or not of its column's type (first offending row).
    """
    if not path.is_file():
        raise DataFormatError(path, "file not found")
    text_cols = {c: str for c, kind in required.items() if kind in ("str", "floats")}
    try:
        df = pd.read_csv(path, dtype=text_cols, keep_default_na=False, na_values=[""], low_memory=False)
    except pd.errors.EmptyDataError:
        raise DataFormatError(path, "empty file (no header, no rows)") from None
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise DataFormatError(path, f"not a readable CSV file: {exc}") from None
    for column in required:
        if column not in df.columns:
            raise DataFormatError(
                path, f"missing column (found: {', '.join(map(str, df.columns))})", column=column
            )
    if len(df) == 0:
        raise DataFormatError(path, "no data rows (empty recording)")
    for column, kind in required.items():
        df[column] = _convert(path, column, kind, df[column])
    return df


def _convert(path: Path, column: str, kind: ColumnType, values: pd.Series) -> pd.Series:
    empty = values.isna().to_numpy()
    if empty.any():
        raise DataFormatError(path, "empty value", column=column, line=_line(int(np.argmax(empty))))
    if kind in ("str", "floats"):
        return values.astype(str)
    numbers = pd.to_numeric(values, errors="coerce")
    bad = numbers.isna().to_numpy()
    if bad.any():
        row = int(np.argmax(bad))
        raise DataFormatError(
            path, f"expected a number, got {values.iloc[row]!r}", column=column, line=_line(row)
        )
    as_float = numbers.to_numpy(dtype=np.float64)
    if kind == "float":
        return pd.Series(as_float, index=values.index)
    bad = as_float != np.round(as_float)
    if bad.any():
        row = int(np.argmax(bad))
        raise DataFormatError(
            path, f"expected an integer, got {values.iloc[row]!r}", column=column, line=_line(row)
        )
    return pd.Series(as_float.astype(np.int64), index=values.index)


def parse_floats(path: Path, column: str, text: str, row: int = 0) -> list[float]:
    """Parse a ``"y;y;y"`` cell of ``column`` at data row ``row`` (0-based) into floats."""
    try:
        return [float(v) for v in text.split(";") if v.strip()]
    except ValueError:
        raise DataFormatError(
            path, f"expected numbers joined by ';', got {text!r}", column=column, line=_line(row)
        ) from None


def check_frames_in_order(
    path: Path, ids: NDArray[np.int64], frames: NDArray[np.int64], id_column: str
) -> None:
    """Check that within each track the rows' frames strictly increase in file order.

    Raises:
        DataFormatError: naming the ``frame`` column and the line of the first row whose frame is not
            greater than the previous row of the same track.
    """
    order = np.argsort(ids, kind="stable")
    same = ids[order][1:] == ids[order][:-1]
    bad = same & (frames[order][1:] <= frames[order][:-1])
    if bad.any():
        k = int(np.argmax(bad))
        row, prev = int(order[k + 1]), int(order[k])
        raise DataFormatError(
            path,
            f"frames out of order for {id_column} {int(ids[row])}: frame {int(frames[row])} after frame "
            f"{int(frames[prev])} (line {_line(prev)})",
            column="frame",
            line=_line(row),
        )


def write_recording_tables(
    tables: Mapping[str, pd.DataFrame], data_dir: Path, recording_id: int, float_format: str
) -> list[Path]:
    """Write each table as ``NN_<suffix>.csv`` into ``data_dir`` (``tables``: suffix -> table, in order).

    Floats are written with ``float_format`` and lines end in a line feed on every platform, so that
    the same tables always give the same bytes.
    """
    data_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for suffix, table in tables.items():
        path = data_dir / f"{recording_id:02d}_{suffix}.csv"
        table.to_csv(path, index=False, float_format=float_format, lineterminator="\n")
        paths.append(path)
    return paths
