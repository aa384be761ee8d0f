"""Recordings in the world frame (metres, y up), and the reader base class.

Every file-format family subclasses :class:`RecordingReader` (:mod:`mtpgo.data.readers` holds the
families and the registry of readers).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from mtpgo.data.csvio import check_frames_in_order, read_table
from mtpgo.data.errors import DataFormatError
from mtpgo.data.features import Road
from mtpgo.datasets import DatasetSpec
from mtpgo.scene import AGENT_CLASSES

__all__ = ["Recording", "RecordingFiles", "RecordingReader", "Track"]

_CLASS_ALIASES = {"truck_bus": "truck"}  # inD-style spelling


@dataclass(frozen=True)
class Track:
    """One track at the recording's frame rate, in the world frame.

    Attributes:
        track_id: ``id`` (highD) or ``trackId`` (rounD).
        frames: (F,) int64, strictly increasing (gaps allowed).
        states: (F, 7) float64 ``[x, y, vx, vy, ax, ay, psi]`` of the box centre.
        length: [m]. width: [m].
        agent_class: a name of :data:`mtpgo.scene.AGENT_CLASSES`.
        driving_direction: highD 1 or 2; 0 on roundabouts.
    """

    track_id: int
    frames: NDArray[np.int64]
    states: NDArray[np.float64]
    length: float
    width: float
    agent_class: str
    driving_direction: int


@dataclass(frozen=True)
class Recording:
    """One recording: its tracks and road context (``roads`` keyed by driving direction, 0 for rounD)."""

    dataset: str
    recording_id: int
    location_id: int | None
    frame_rate: float
    tracks: tuple[Track, ...]
    roads: dict[int, Road]
    files: tuple[Path, ...]
    background: Path | None

    def road_for(self, track: Track) -> Road:
        """The road context of ``track``'s driving direction."""
        return self.roads[track.driving_direction]


@dataclass(frozen=True)
class RecordingFiles:
    """The files of recording ``prefix`` (e.g. ``"01"``)."""

    prefix: str
    tracks: Path
    tracks_meta: Path
    recording_meta: Path
    background: Path | None

    @property
    def csvs(self) -> tuple[Path, Path, Path]:
        """The three CSV files: tracks, tracks meta and recording meta."""
        return self.tracks, self.tracks_meta, self.recording_meta


def _class_name(path: Path, value: str, row: int) -> str:
    name = _CLASS_ALIASES.get(value.strip().lower(), value.strip().lower())
    if name not in AGENT_CLASSES:
        raise DataFormatError(
            path, f"unknown class {value!r}; valid: {', '.join(AGENT_CLASSES)}", column="class", line=row + 2
        )
    return name


def _meta_index(
    files: RecordingFiles, tracks_ids: NDArray[np.int64], meta_ids: NDArray[np.int64], col: str
) -> NDArray[np.int64]:
    """Row of tracksMeta for each tracks row; unknown ids are an error."""
    lookup = pd.Index(meta_ids)
    if not lookup.is_unique:
        dup = int(np.argmax(lookup.duplicated()))
        raise DataFormatError(
            files.tracks_meta, f"duplicate {col} {int(meta_ids[dup])}", column=col, line=dup + 2
        )
    rows = lookup.get_indexer(pd.Index(tracks_ids))
    if (rows < 0).any():
        row = int(np.argmax(rows < 0))
        raise DataFormatError(
            files.tracks,
            f"{col} {int(tracks_ids[row])} is not in {files.tracks_meta.name}",
            column=col,
            line=row + 2,
        )
    return rows.astype(np.int64)


class RecordingReader(ABC):
    """Reads one file-format family into :class:`Recording`; a subclass per family fills in the hooks.

    The data set's :class:`~mtpgo.datasets.DatasetSpec` names the columns (``columns``, ``track_id``,
    ``recording_id``); the subclass knows what they mean.
    """

    # whether the family's road comes with a locations.json next to the recordings (a cache input)
    uses_locations: ClassVar[bool] = False

    def __init__(self, spec: DatasetSpec) -> None:
        self.spec = spec

    def directions(self, files: RecordingFiles, meta: pd.DataFrame) -> NDArray[np.int64]:  # noqa: ARG002 (hook)
        """Driving direction of each tracksMeta row (0: one road for the whole recording)."""
        return np.zeros(len(meta), dtype=np.int64)

    @abstractmethod
    def states(self, df: pd.DataFrame, direction: NDArray[np.int64]) -> NDArray[np.float64]:
        """World-frame ``[x, y, vx, vy, ax, ay, psi]`` of each tracks row (``direction``: its track's)."""
        raise NotImplementedError

    def sizes(self, meta: pd.DataFrame) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(length, width)`` [m] of each tracksMeta row."""
        return meta["length"].to_numpy(dtype=np.float64), meta["width"].to_numpy(dtype=np.float64)

    @abstractmethod
    def roads(
        self,
        files: RecordingFiles,
        rec: pd.DataFrame,
        location_id: int | None,
        tracks: Sequence[Track],
        frame_rate: float,
        centre: tuple[float, float] | None,
    ) -> dict[int, Road]:
        """The road of each driving direction."""
        raise NotImplementedError

    @abstractmethod
    def meters_per_pixel(self, recording: Recording) -> float:
        """The scale of the provider's background image of ``recording`` [m/px]."""
        raise NotImplementedError

    def read(self, files: RecordingFiles, centre: tuple[float, float] | None = None) -> Recording:
        """Read and check one recording (see the module docstring for the conversions)."""
        spec, req, id_col = self.spec, self.spec.columns, self.spec.track_id
        rec = read_table(files.recording_meta, req["recordingMeta"])
        if len(rec) != 1:
            raise DataFormatError(files.recording_meta, f"expected one data row, found {len(rec)}", line=3)
        frame_rate = float(rec["frameRate"].iloc[0])
        if not frame_rate > 0:
            raise DataFormatError(
                files.recording_meta, f"must be positive, got {frame_rate}", column="frameRate", line=2
            )
        rec_id = int(rec[spec.recording_id].iloc[0])
        location_id = int(rec["locationId"].iloc[0]) if "locationId" in rec.columns else None
        meta = read_table(files.tracks_meta, req["tracksMeta"])
        df = read_table(files.tracks, req["tracks"])
        ids = df[id_col].to_numpy(dtype=np.int64)
        frames = df["frame"].to_numpy(dtype=np.int64)
        check_frames_in_order(files.tracks, ids, frames, id_col)
        meta_rows = _meta_index(files, ids, meta[id_col].to_numpy(dtype=np.int64), id_col)
        classes = [_class_name(files.tracks_meta, v, i) for i, v in enumerate(meta["class"])]
        direction = self.directions(files, meta)
        states = self.states(df, direction[meta_rows])
        lengths, widths = self.sizes(meta)
        order = np.lexsort((frames, ids))
        starts = np.flatnonzero(np.r_[True, ids[order][1:] != ids[order][:-1]])
        tracks = []
        for part in np.split(order, starts[1:]):
            m = int(meta_rows[part[0]])
            tracks.append(
                Track(
                    int(ids[part[0]]),
                    frames[part],
                    states[part],
                    float(lengths[m]),
                    float(widths[m]),
                    classes[m],
                    int(direction[m]),
                )
            )
        roads = self.roads(files, rec, location_id, tracks, frame_rate, centre)
        return Recording(
            spec.name, rec_id, location_id, frame_rate, tuple(tracks), roads, files.csvs, files.background
        )
