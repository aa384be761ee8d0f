"""Readers for highD and rounD recordings, into world-frame tracks (metres, y up).

One :class:`~mtpgo.data.recording.RecordingReader` subclass per file-format family, in :data:`READERS`.

Conversions (see :mod:`mtpgo.data.formats` for the native layouts):

- highD: centre = ``(x + width / 2, y + height / 2)`` in the image frame, then ``y -> -y`` for
  positions, velocities, accelerations and lane markings; length = ``width``, width = ``height``
  (tracksMeta); yaw = ``atan2(vy, vx)`` of the world velocity (highD has no heading), or the driving
  direction's heading (0 or pi) below 0.5 m/s. ``drivingDirection`` 1 uses ``upperLaneMarkings``,
  2 ``lowerLaneMarkings``. Classes ``Car``/``Truck`` become ``car``/``truck``.
- rounD: positions, velocities and accelerations as they are (already y up); yaw = ``heading`` in
  radians, wrapped to (-pi, pi]. Length and width from tracksMeta. The roundabout centre comes from,
  in order: the ``centre`` argument, a ``locations.json`` next to the recordings mapping ``locationId``
  to ``{"centre": [x, y]}``, or an estimate from the recording's own trajectories
  (:func:`mtpgo.data.centre.estimate_centre`). The ring (``innerRadius``, ``outerRadius``) comes
  from the same ``locations.json`` entry (the SUMO generator writes it), else from the vehicles that
  circle the centre (:func:`mtpgo.data.centre.estimate_ring`); rounD's lanelet2 maps are not read.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import ClassVar

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from typing_extensions import override

from mtpgo.data.centre import estimate_centre, estimate_ring
from mtpgo.data.csvio import parse_floats
from mtpgo.data.errors import DataFormatError
from mtpgo.data.features import HighwayRoad, Road, RoundaboutRoad, wrap_angle
from mtpgo.data.formats import FILE_SUFFIX, VEHICLE_CLASSES
from mtpgo.data.recording import Recording, RecordingFiles, RecordingReader, Track
from mtpgo.datasets import dataset_spec

__all__ = [
    "HIGHD_METERS_PER_PIXEL",
    "LOCATIONS_FILE",
    "READERS",
    "ROUND_IMAGE_SCALE",
    "HighDReader",
    "Recording",
    "RecordingFiles",
    "RecordingReader",
    "RounDReader",
    "Track",
    "find_recordings",
    "read_recording",
    "read_recordings",
    "reader_for",
]

log = logging.getLogger(__name__)

LOCATIONS_FILE = "locations.json"
_MIN_RING_SAMPLES = 20  # circling samples a recording needs for its own ring estimate
_MIN_HEADING_SPEED = 0.5  # m/s, below it highD yaw falls back to the driving direction
# the background images' scale conventions (lxd-io's): highD 0.1 m/px down-scaled by 4, rounD
# orthoPxToMeter down-scaled by 10
HIGHD_METERS_PER_PIXEL = 0.4
ROUND_IMAGE_SCALE = 10


def find_recordings(raw: Path, dataset: str) -> list[RecordingFiles]:
    """Recordings under ``raw`` (the provider's folder: files in ``raw`` or ``raw/data``), by number.

    A recording is named by its ``NN_tracks.csv``; its meta files must exist (else
    :class:`DataFormatError`), the background image is optional (a warning).
    """
    spec = dataset_spec(dataset)
    raw = Path(raw)
    if not raw.is_dir():
        raise DataFormatError(raw, "not a directory")
    folders = [raw, raw / "data"] if (raw / "data").is_dir() else [raw]
    suffix = FILE_SUFFIX["tracks"]
    found: dict[str, RecordingFiles] = {}
    for folder in folders:
        for tracks in sorted(folder.glob(f"*{suffix}")):
            prefix = tracks.name[: -len(suffix)]
            if not re.fullmatch(r"\d+", prefix) or prefix in found:
                continue
            meta, rec = (folder / f"{prefix}{FILE_SUFFIX[k]}" for k in ("tracksMeta", "recordingMeta"))
            for path in (meta, rec):
                if not path.is_file():
                    raise DataFormatError(path, f"file not found (needed by {tracks.name})")
            images = [folder / f"{prefix}{s}" for s in spec.background]
            background = next((p for p in images if p.is_file()), None)
            if background is None:
                log.warning(
                    "recording %s: no background image (%s)", prefix, ", ".join(p.name for p in images)
                )
            found[prefix] = RecordingFiles(prefix, tracks, meta, rec, background)
    if not found:
        raise DataFormatError(raw, f"no recordings (*{suffix}) in this folder or its data/ folder")
    return sorted(found.values(), key=lambda f: int(f.prefix))


def _highway_states(df: pd.DataFrame, direction: NDArray[np.int64]) -> NDArray[np.float64]:
    x = df["x"].to_numpy() + 0.5 * df["width"].to_numpy()
    y = -(df["y"].to_numpy() + 0.5 * df["height"].to_numpy())
    vx, vy = df["xVelocity"].to_numpy(), -df["yVelocity"].to_numpy()
    ax, ay = df["xAcceleration"].to_numpy(), -df["yAcceleration"].to_numpy()
    fallback = np.where(direction == 1, np.pi, 0.0)
    psi = np.where(np.hypot(vx, vy) >= _MIN_HEADING_SPEED, np.arctan2(vy, vx), fallback)
    return np.stack([x, y, vx, vy, ax, ay, wrap_angle(psi)], axis=1)


def _roundabout_states(df: pd.DataFrame) -> NDArray[np.float64]:
    cols = ["xCenter", "yCenter", "xVelocity", "yVelocity", "xAcceleration", "yAcceleration"]
    states = np.empty((len(df), 7))
    states[:, :6] = df[cols].to_numpy(dtype=np.float64)
    states[:, 6] = wrap_angle(np.deg2rad(df["heading"].to_numpy(dtype=np.float64)))
    return states


def _highway_roads(files: RecordingFiles, rec: pd.DataFrame) -> dict[int, Road]:
    roads: dict[int, Road] = {}
    for direction, column in ((1, "upperLaneMarkings"), (2, "lowerLaneMarkings")):
        markings = parse_floats(files.recording_meta, column, str(rec[column].iloc[0]))
        try:
            roads[direction] = HighwayRoad([-m for m in markings], direction)
        except ValueError as exc:
            raise DataFormatError(files.recording_meta, str(exc), column=column, line=2) from None
    return roads


def _location(
    files: RecordingFiles, location_id: int | None
) -> tuple[tuple[float, float], tuple[float, float] | None] | None:
    """``(centre, (inner, outer) or None)`` of the location in ``locations.json``, if it has one."""
    path = files.tracks.parent / LOCATIONS_FILE
    if location_id is None or not path.is_file():
        return None
    try:
        entry = json.loads(path.read_text()).get(str(location_id))
        if entry is None:
            return None
        cx, cy = (float(v) for v in entry["centre"])
        ring = None
        if "innerRadius" in entry or "outerRadius" in entry:
            ring = (float(entry["innerRadius"]), float(entry["outerRadius"]))
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        raise DataFormatError(
            path,
            f'expected {{"<locationId>": {{"centre": [x, y], "innerRadius": r, "outerRadius": R}}}}: {exc}',
        ) from None
    return (cx, cy), ring


def _roundabout_road(
    files: RecordingFiles,
    location_id: int | None,
    tracks: Sequence[Track],
    frame_rate: float,
    centre: tuple[float, float] | None,
) -> RoundaboutRoad:
    """The centre from ``centre``, ``locations.json`` or the tracks; the ring from the file or the tracks."""
    known = _location(files, location_id)
    ring = known[1] if known is not None and centre is None else None
    xy = (
        centre
        or (known[0] if known is not None else None)
        or estimate_centre(tracks, frame_rate, files.tracks)
    )
    if ring is None:
        states = np.concatenate(
            [t.states for t in tracks if t.agent_class in VEHICLE_CLASSES] or [np.empty((0, 7))]
        )
        inner, outer, found = estimate_ring(states[:, 0:2], states[:, 2:4], xy, min_samples=_MIN_RING_SAMPLES)
        if not found:
            log.warning(
                "%s: too few circling samples for the ring; taking a %.0f m ring", files.tracks.name, outer
            )
        ring = (inner, outer)
    try:
        return RoundaboutRoad(xy, *ring)
    except ValueError as exc:
        raise DataFormatError(files.tracks.parent / LOCATIONS_FILE, str(exc)) from None


class HighDReader(RecordingReader):
    """highD: image-frame boxes (upper-left corner, y down), two driving directions, lane markings."""

    @override
    def directions(self, files: RecordingFiles, meta: pd.DataFrame) -> NDArray[np.int64]:
        direction = meta["drivingDirection"].to_numpy(dtype=np.int64)
        bad = ~np.isin(direction, (1, 2))
        if bad.any():
            row = int(np.argmax(bad))
            raise DataFormatError(
                files.tracks_meta,
                f"must be 1 or 2, got {direction[row]}",
                column="drivingDirection",
                line=row + 2,
            )
        return direction

    @override
    def states(self, df: pd.DataFrame, direction: NDArray[np.int64]) -> NDArray[np.float64]:
        return _highway_states(df, direction)

    @override
    def sizes(self, meta: pd.DataFrame) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return meta["width"].to_numpy(dtype=np.float64), meta["height"].to_numpy(dtype=np.float64)

    @override
    def roads(
        self,
        files: RecordingFiles,
        rec: pd.DataFrame,
        location_id: int | None,
        tracks: Sequence[Track],
        frame_rate: float,
        centre: tuple[float, float] | None,
    ) -> dict[int, Road]:
        return _highway_roads(files, rec)

    @override
    def meters_per_pixel(self, recording: Recording) -> float:
        return HIGHD_METERS_PER_PIXEL


class RounDReader(RecordingReader):
    """rounD (and its family, inD/exiD): box centres in a y-up local frame, heading in degrees."""

    uses_locations: ClassVar[bool] = True

    @override
    def states(self, df: pd.DataFrame, direction: NDArray[np.int64]) -> NDArray[np.float64]:
        return _roundabout_states(df)

    @override
    def roads(
        self,
        files: RecordingFiles,
        rec: pd.DataFrame,
        location_id: int | None,
        tracks: Sequence[Track],
        frame_rate: float,
        centre: tuple[float, float] | None,
    ) -> dict[int, Road]:
        return {0: _roundabout_road(files, location_id, tracks, frame_rate, centre)}

    @override
    def meters_per_pixel(self, recording: Recording) -> float:
        meta = pd.read_csv(recording.files[2])
        return float(meta["orthoPxToMeter"].iloc[0]) * ROUND_IMAGE_SCALE


# file-format family (DatasetSpec.reader) -> its reader
READERS: dict[str, type[RecordingReader]] = {"highd": HighDReader, "round": RounDReader}


def reader_for(dataset: str) -> RecordingReader:
    """The reader of ``dataset``'s format family.

    Raises:
        ValueError: unknown data set, or its spec names a format family without a reader.
    """
    spec = dataset_spec(dataset)
    if spec.reader not in READERS:
        raise ValueError(f"dataset {dataset!r}: no reader {spec.reader!r}; valid: {', '.join(READERS)}")
    return READERS[spec.reader](spec)


def read_recording(
    files: RecordingFiles, dataset: str, centre: tuple[float, float] | None = None
) -> Recording:
    """Read and check one recording with ``dataset``'s reader (see the module docstring).

    Raises:
        DataFormatError: any file, column, type or ordering problem, naming file, column and line.
    """
    return reader_for(dataset).read(files, centre)


def read_recordings(
    raw: Path, dataset: str, centre: tuple[float, float] | None = None
) -> Iterator[Recording]:
    """Read every recording under ``raw`` in order of its number (lazily, one at a time)."""
    for files in find_recordings(raw, dataset):
        yield read_recording(files, dataset, centre)
