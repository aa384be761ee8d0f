"""Write simulated roundabout traffic as a rounD recording.

rounD conventions reproduced here: positions are box centres in a local metric frame whose origin is the
upper-left corner of the background image (UTM ``xUtmOrigin, yUtmOrigin``), x east, y north, so every
``yCenter`` inside the image is negative; ``heading`` is in degrees counter-clockwise from +x in
[0, 360); lon/lat velocities and accelerations are the world-frame ones rotated into the vehicle's
heading; frames and track ids count from 0; ``trackLifetime`` counts frames since the track's first.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from mtpgo.data.csvio import write_recording_tables
from mtpgo.data.synth.kinematics import crop_tracks
from mtpgo.data.synth.scenarios import RoundaboutScenario

__all__ = [
    "ROUND_RECORDING_META_COLUMNS",
    "ROUND_TRACKS_COLUMNS",
    "ROUND_TRACKS_META_COLUMNS",
    "VRU_CLASSES",
    "RoundRecording",
    "round_recording",
    "write_round",
]

ROUND_TRACKS_COLUMNS: tuple[str, ...] = (
    "recordingId", "trackId", "frame", "trackLifetime", "xCenter", "yCenter", "heading", "width", "length",
    "xVelocity", "yVelocity", "xAcceleration", "yAcceleration", "lonVelocity", "latVelocity",
    "lonAcceleration", "latAcceleration",
)  # fmt: skip
ROUND_TRACKS_META_COLUMNS: tuple[str, ...] = (
    "recordingId", "trackId", "initialFrame", "finalFrame", "numFrames", "width", "length", "class",
)  # fmt: skip
ROUND_RECORDING_META_COLUMNS: tuple[str, ...] = (
    "recordingId", "locationId", "frameRate", "speedLimit", "weekday", "startTime", "duration", "numTracks",
    "numVehicles", "numVRUs", "latLocation", "lonLocation", "xUtmOrigin", "yUtmOrigin", "orthoPxToMeter",
)  # fmt: skip
# classes counted as vulnerable road users in numVRUs
VRU_CLASSES: tuple[str, ...] = ("pedestrian", "bicycle")
_WEEKDAYS = ("monday", "tuesday", "wednesday", "thursday", "friday", "saturday", "sunday")


@dataclass
class RoundRecording:
    """The three rounD tables of one recording and the roundabout centre in its local frame."""

    tracks: pd.DataFrame
    tracks_meta: pd.DataFrame
    recording_meta: pd.DataFrame
    centre: tuple[float, float]


def round_recording(
    traj: pd.DataFrame,
    labels: dict[str, str],
    scn: RoundaboutScenario,
    recording_id: int,
    num_frames: int,
    rng: np.random.Generator,
) -> RoundRecording:
    """Turn centre trajectories (world frame centred on the roundabout, frames from 0) into rounD tables.

    Args:
        traj: trajectories as returned by :func:`~mtpgo.data.synth.kinematics.to_trajectories`.
        labels: SUMO vType id -> rounD class.
        scn: the scenario (recorded area, site meta data).
        recording_id: the rounD recording id.
        num_frames: recorded frames; rounD frames are 0 .. ``num_frames - 1``.
        rng: draws the cosmetic meta data (weekday, start hour).
    """
    h = scn.half_extent
    x, y = traj["x"].to_numpy(), traj["y"].to_numpy()
    inside = (np.abs(x) <= h) & (np.abs(y) <= h) & (traj["frame"].to_numpy() < num_frames)
    t = crop_tracks(traj, inside, first_id=0)
    psi = t["psi"].to_numpy()
    c, s = np.cos(psi), np.sin(psi)
    vx, vy, ax, ay = (t[k].to_numpy() for k in ("vx", "vy", "ax", "ay"))
    frame, track = t["frame"].to_numpy(), t["track"].to_numpy()
    start = t.groupby("track")["frame"].transform("min").to_numpy()
    heading = np.mod(np.degrees(psi), 360.0)
    heading[heading >= 360.0 - 5e-6] = 0.0  # written with 5 decimals: keep it in [0, 360)
    tracks = pd.DataFrame(
        {
            "recordingId": recording_id,
            "trackId": track,
            "frame": frame,
            "trackLifetime": frame - start,
            "xCenter": t["x"].to_numpy() + h,
            "yCenter": t["y"].to_numpy() - h,
            "heading": heading,
            "width": t["width"].to_numpy(),
            "length": t["length"].to_numpy(),
            "xVelocity": vx,
            "yVelocity": vy,
            "xAcceleration": ax,
            "yAcceleration": ay,
            "lonVelocity": c * vx + s * vy,
            "latVelocity": -s * vx + c * vy,
            "lonAcceleration": c * ax + s * ay,
            "latAcceleration": -s * ax + c * ay,
        },
        columns=list(ROUND_TRACKS_COLUMNS),
    )
    g = tracks.groupby("trackId", sort=True)
    cls = t.groupby("track", sort=True)["vtype"].first().map(labels).to_numpy()
    meta = pd.DataFrame(
        {
            "recordingId": recording_id,
            "trackId": g["trackId"].first().to_numpy(),
            "initialFrame": g["frame"].min().to_numpy(),
            "finalFrame": g["frame"].max().to_numpy(),
            "numFrames": g["frame"].size().to_numpy(),
            "width": g["width"].first().to_numpy(),
            "length": g["length"].first().to_numpy(),
            "class": cls,
        },
        columns=list(ROUND_TRACKS_META_COLUMNS),
    )
    n_vru = int(np.isin(meta["class"], VRU_CLASSES).sum())
    frame_rate = 25
    row = {
        "recordingId": recording_id,
        "locationId": scn.location_id,
        "frameRate": frame_rate,
        "speedLimit": scn.speed_limit,
        "weekday": _WEEKDAYS[int(rng.integers(0, 7))],
        "startTime": int(rng.integers(7, 18)),
        # rounD frames run 0 .. duration * frameRate
        "duration": (num_frames - 1) / frame_rate,
        "numTracks": len(meta),
        "numVehicles": len(meta) - n_vru,
        "numVRUs": n_vru,
        "latLocation": scn.lat_location,
        "lonLocation": scn.lon_location,
        "xUtmOrigin": scn.utm_origin[0],
        "yUtmOrigin": scn.utm_origin[1],
        "orthoPxToMeter": scn.ortho_px_to_meter,
    }
    rec = pd.DataFrame([row], columns=list(ROUND_RECORDING_META_COLUMNS))
    return RoundRecording(tracks=tracks, tracks_meta=meta, recording_meta=rec, centre=(h, -h))


def write_round(rec: RoundRecording, data_dir: Path, recording_id: int) -> list[Path]:
    """Write ``NN_tracks.csv``, ``NN_tracksMeta.csv`` and ``NN_recordingMeta.csv`` into ``data_dir``."""
    tables = {"tracks": rec.tracks, "tracksMeta": rec.tracks_meta, "recordingMeta": rec.recording_meta}
    return write_recording_tables(tables, data_dir, recording_id, "%.5f")
