"""Every validation error names the file, the column and the CSV line (header = line 1)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pytest
from _data_recordings import straight_highd, straight_round, write_highd, write_round

from mtpgo.data.errors import DataFormatError
from mtpgo.data.readers import read_recordings


def _highd(tmp_path: Path) -> Path:
    write_highd(
        tmp_path, 1, [straight_highd(1, 1, 4, 300.0, 13.0, -30.0), straight_highd(2, 1, 4, 10.0, 27.0, 25.0)]
    )
    return tmp_path


def _round(tmp_path: Path) -> Path:
    write_round(
        tmp_path,
        1,
        [straight_round(1, 0, 4, 0.0, 0.0, 3.0, 0.0), straight_round(2, 0, 4, 5.0, 0.0, 3.0, 0.0)],
    )
    return tmp_path


def _edit(name: str, change: Callable[[pd.DataFrame], pd.DataFrame]) -> Callable[[Path], None]:
    def apply(folder: Path) -> None:
        path = folder / name
        df = pd.read_csv(path, dtype=str, keep_default_na=False)
        change(df).to_csv(path, index=False)

    return apply


def _set(column: str, row: int, value: str) -> Callable[[pd.DataFrame], pd.DataFrame]:
    def change(df: pd.DataFrame) -> pd.DataFrame:
        df.loc[row, column] = value
        return df

    return change


def _remove(path: str) -> Callable[[Path], None]:
    return lambda folder: (folder / path).unlink()


# (dataset, mutation, file in the message, column, line, words in the message)
CASES = [
    ("highd", _remove("01_tracksMeta.csv"), "01_tracksMeta.csv", None, None, "file not found"),
    (
        "highd",
        _edit("01_tracks.csv", lambda d: d.drop(columns="xVelocity")),
        "01_tracks.csv",
        "xVelocity",
        None,
        "missing column",
    ),
    (
        "highd",
        _edit("01_tracks.csv", _set("yVelocity", 5, "fast")),
        "01_tracks.csv",
        "yVelocity",
        7,
        "expected a number, got 'fast'",
    ),
    (
        "highd",
        _edit("01_tracks.csv", _set("frame", 2, "3.5")),
        "01_tracks.csv",
        "frame",
        4,
        "expected an integer",
    ),
    ("highd", _edit("01_tracks.csv", _set("x", 3, "")), "01_tracks.csv", "x", 5, "empty value"),
    ("highd", _edit("01_tracks.csv", lambda d: d.iloc[:0]), "01_tracks.csv", None, None, "empty recording"),
    (
        "highd",
        _edit("01_tracks.csv", _set("frame", 6, "1")),
        "01_tracks.csv",
        "frame",
        8,
        "frames out of order for id 2",
    ),
    (
        "highd",
        _edit("01_tracks.csv", _set("id", 7, "9")),
        "01_tracks.csv",
        "id",
        9,
        "id 9 is not in 01_tracksMeta.csv",
    ),
    (
        "highd",
        _edit("01_tracksMeta.csv", _set("class", 1, "Tram")),
        "01_tracksMeta.csv",
        "class",
        3,
        "unknown class 'Tram'",
    ),
    (
        "highd",
        _edit("01_tracksMeta.csv", _set("drivingDirection", 0, "3")),
        "01_tracksMeta.csv",
        "drivingDirection",
        2,
        "must be 1 or 2",
    ),
    (
        "highd",
        _edit("01_recordingMeta.csv", _set("upperLaneMarkings", 0, "8;x;15")),
        "01_recordingMeta.csv",
        "upperLaneMarkings",
        2,
        "joined by ';'",
    ),
    (
        "highd",
        _edit("01_recordingMeta.csv", _set("lowerLaneMarkings", 0, "22")),
        "01_recordingMeta.csv",
        "lowerLaneMarkings",
        2,
        "at least two",
    ),
    (
        "highd",
        _edit("01_recordingMeta.csv", _set("frameRate", 0, "0")),
        "01_recordingMeta.csv",
        "frameRate",
        2,
        "must be positive",
    ),
    (
        "round",
        _edit("01_tracks.csv", lambda d: d.drop(columns="heading")),
        "01_tracks.csv",
        "heading",
        None,
        "missing column",
    ),
    (
        "round",
        _edit("01_tracks.csv", _set("xCenter", 6, "1,5")),
        "01_tracks.csv",
        "xCenter",
        8,
        "expected a number, got '1,5'",
    ),
    (
        "round",
        _edit("01_tracks.csv", _set("frame", 3, "0")),
        "01_tracks.csv",
        "frame",
        5,
        "frames out of order for trackId 1",
    ),
    (
        "round",
        _edit("01_tracksMeta.csv", _set("trackId", 1, "1")),
        "01_tracksMeta.csv",
        "trackId",
        3,
        "duplicate trackId 1",
    ),
    (
        "round",
        _edit("01_tracksMeta.csv", lambda d: d.drop(columns="class")),
        "01_tracksMeta.csv",
        "class",
        None,
        "missing column",
    ),
    ("round", _remove("01_recordingMeta.csv"), "01_recordingMeta.csv", None, None, "file not found"),
]


@pytest.mark.parametrize(("dataset", "mutate", "file", "column", "line", "words"), CASES)
def test_error_names_file_column_and_line(
    tmp_path: Path,
    dataset: str,
    mutate: Callable[[Path], None],
    file: str,
    column: str | None,
    line: int | None,
    words: str,
) -> None:
    folder = _highd(tmp_path) if dataset == "highd" else _round(tmp_path)
    mutate(folder)
    with pytest.raises(DataFormatError) as info:
        list(read_recordings(folder, dataset, centre=(0.0, 0.0) if dataset == "round" else None))
    err = info.value
    message = str(err)
    assert err.path.name == file and file in message
    assert err.column == column and (column is None or f"column {column!r}" in message)
    assert err.line == line and (line is None or f"line {line}" in message)
    assert words in message
    assert isinstance(err, ValueError)


def test_empty_file_without_header(tmp_path: Path) -> None:
    folder = _highd(tmp_path)
    (folder / "01_tracks.csv").write_text("")
    with pytest.raises(DataFormatError, match=r"01_tracks.csv: empty file"):
        list(read_recordings(folder, "highd"))
