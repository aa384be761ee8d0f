"""Tiny hand-made highD/rounD recordings for the data tests (every column of the provider's layout)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from PIL import Image

from mtpgo.data.formats import COLUMNS

RATE = 25.0


@dataclass
class HighDTrack:
    """A highD track in the *image* frame (y down): centre position, velocity and acceleration."""

    id: int
    frames: NDArray[np.int64]
    xc: NDArray[np.float64]
    yc: NDArray[np.float64]
    vx: NDArray[np.float64]
    vy: NDArray[np.float64]
    direction: int
    length: float = 4.5
    width: float = 1.8
    cls: str = "Car"
    ax: NDArray[np.float64] | None = None
    ay: NDArray[np.float64] | None = None


def straight_highd(
    tid: int, start: int, n: int, x0: float, y0: float, vx: float, vy: float = 0.0, **kw: object
) -> HighDTrack:
    """Constant-velocity highD track (image frame) over frames ``start .. start + n - 1``."""
    frames = np.arange(start, start + n)
    t = (frames - start) / RATE
    ones = np.ones(n)
    direction = kw.pop("direction", 1 if vx < 0 else 2)
    return HighDTrack(tid, frames, x0 + vx * t, y0 + vy * t, vx * ones, vy * ones, direction, **kw)  # type: ignore[arg-type]


def write_highd(
    folder: Path,
    rec_id: int,
    tracks: Sequence[HighDTrack],
    upper: Sequence[float] = (8.0, 11.5, 15.0, 18.5),
    lower: Sequence[float] = (22.0, 25.5, 29.0, 32.5),
    frame_rate: float = RATE,
    image: bool = True,
) -> Path:
    """Write ``NN_tracks.csv``, ``NN_tracksMeta.csv``, ``NN_recordingMeta.csv`` (+ ``NN_highway.png``)."""
    folder.mkdir(parents=True, exist_ok=True)
    p = f"{rec_id:02d}"
    rows = []
    for tr in tracks:
        n = len(tr.frames)
        zeros = np.zeros(n)
        cols = {c: zeros for c in COLUMNS["highd"]["tracks"]}
        cols |= {
            "frame": tr.frames,
            "id": np.full(n, tr.id),
            "x": tr.xc - tr.length / 2,
            "y": tr.yc - tr.width / 2,
            "width": np.full(n, tr.length),
            "height": np.full(n, tr.width),
            "xVelocity": tr.vx,
            "yVelocity": tr.vy,
            "xAcceleration": zeros if tr.ax is None else tr.ax,
            "yAcceleration": zeros if tr.ay is None else tr.ay,
            "laneId": np.full(n, 2),
        }
        rows.append(pd.DataFrame(cols))
    pd.concat(rows).to_csv(folder / f"{p}_tracks.csv", index=False)
    meta = [
        {c: 0 for c in COLUMNS["highd"]["tracksMeta"]}
        | {
            "id": tr.id,
            "width": tr.length,
            "height": tr.width,
            "initialFrame": int(tr.frames[0]),
            "finalFrame": int(tr.frames[-1]),
            "numFrames": len(tr.frames),
            "class": tr.cls,
            "drivingDirection": tr.direction,
        }
        for tr in tracks
    ]
    pd.DataFrame(meta, columns=list(COLUMNS["highd"]["tracksMeta"])).to_csv(
        folder / f"{p}_tracksMeta.csv", index=False
    )
    last = max(int(tr.frames[-1]) for tr in tracks)
    rec = {c: 0 for c in COLUMNS["highd"]["recordingMeta"]} | {
        "id": rec_id,
        "frameRate": frame_rate,
        "locationId": 1,
        "speedLimit": -1,
        "startTime": "08:00",
        "duration": last / frame_rate,
        "upperLaneMarkings": ";".join(f"{m:.2f}" for m in upper),
        "lowerLaneMarkings": ";".join(f"{m:.2f}" for m in lower),
    }
    pd.DataFrame([rec], columns=list(COLUMNS["highd"]["recordingMeta"])).to_csv(
        folder / f"{p}_recordingMeta.csv", index=False
    )
    if image:
        Image.new("RGB", (40, 10), (90, 90, 90)).save(folder / f"{p}_highway.png")
    return folder


@dataclass
class RounDTrack:
    """A rounD track in its local frame (y up): centre, velocity, heading [deg]."""

    id: int
    frames: NDArray[np.int64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    vx: NDArray[np.float64]
    vy: NDArray[np.float64]
    heading: NDArray[np.float64]
    cls: str = "car"
    length: float = 4.5
    width: float = 1.8
    ax: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    ay: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))


def straight_round(
    tid: int, start: int, n: int, x0: float, y0: float, vx: float, vy: float, cls: str = "car", **kw: object
) -> RounDTrack:
    """Constant-velocity rounD track, heading along the velocity (0 if standing)."""
    frames = np.arange(start, start + n)
    t = (frames - start) / RATE
    ones = np.ones(n)
    heading = np.degrees(np.arctan2(vy, vx)) % 360 * ones
    return RounDTrack(tid, frames, x0 + vx * t, y0 + vy * t, vx * ones, vy * ones, heading, cls, **kw)  # type: ignore[arg-type]


def circling_round(
    tid: int, start: int, n: int, centre: tuple[float, float], radius: float, speed: float, phase: float = 0.0
) -> RounDTrack:
    """A car driving counter-clockwise on a circle at constant speed (accelerations included)."""
    frames = np.arange(start, start + n)
    w = speed / radius
    a = phase + w * (frames - start) / RATE
    x, y = centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)
    vx, vy = -speed * np.sin(a), speed * np.cos(a)
    ax, ay = -speed * w * np.cos(a), -speed * w * np.sin(a)
    heading = np.degrees(a + np.pi / 2) % 360
    return RounDTrack(tid, frames, x, y, vx, vy, heading, ax=ax, ay=ay)


def write_round(
    folder: Path, rec_id: int, tracks: Sequence[RounDTrack], frame_rate: float = RATE, location_id: int = 0
) -> Path:
    """Write the three rounD CSVs and ``NN_background.png``."""
    folder.mkdir(parents=True, exist_ok=True)
    p = f"{rec_id:02d}"
    rows = []
    for tr in tracks:
        n = len(tr.frames)
        zeros = np.zeros(n)
        cols = {c: zeros for c in COLUMNS["round"]["tracks"]}
        cols |= {
            "recordingId": np.full(n, rec_id),
            "trackId": np.full(n, tr.id),
            "frame": tr.frames,
            "trackLifetime": np.arange(n),
            "xCenter": tr.x,
            "yCenter": tr.y,
            "heading": tr.heading,
            "width": np.full(n, tr.width),
            "length": np.full(n, tr.length),
            "xVelocity": tr.vx,
            "yVelocity": tr.vy,
            "xAcceleration": tr.ax if len(tr.ax) else zeros,
            "yAcceleration": tr.ay if len(tr.ay) else zeros,
            "lonVelocity": np.hypot(tr.vx, tr.vy),
        }
        rows.append(pd.DataFrame(cols))
    pd.concat(rows).to_csv(folder / f"{p}_tracks.csv", index=False)
    meta = [
        {
            "recordingId": rec_id,
            "trackId": tr.id,
            "initialFrame": int(tr.frames[0]),
            "finalFrame": int(tr.frames[-1]),
            "numFrames": len(tr.frames),
            "width": tr.width,
            "length": tr.length,
            "class": tr.cls,
        }
        for tr in tracks
    ]
    pd.DataFrame(meta, columns=list(COLUMNS["round"]["tracksMeta"])).to_csv(
        folder / f"{p}_tracksMeta.csv", index=False
    )
    last = max(int(tr.frames[-1]) for tr in tracks)
    rec = {c: 0 for c in COLUMNS["round"]["recordingMeta"]} | {
        "recordingId": rec_id,
        "locationId": location_id,
        "frameRate": frame_rate,
        "startTime": 8,
        "duration": last / frame_rate,
        "numTracks": len(tracks),
        "orthoPxToMeter": 0.1,
    }
    pd.DataFrame([rec], columns=list(COLUMNS["round"]["recordingMeta"])).to_csv(
        folder / f"{p}_recordingMeta.csv", index=False
    )
    Image.new("RGB", (10, 10), (90, 90, 90)).save(folder / f"{p}_background.png")
    return folder
