"""Write simulated highway traffic as a highD recording.

highD conventions reproduced here: the image frame has x to the right and y DOWN, in metres, origin at
the upper-left corner of the recorded section; ``x, y`` of a track row are the upper-left corner of the
axis-aligned bounding box, ``width`` is the box extent along x (the vehicle length) and ``height`` along
y (the vehicle width); velocities and accelerations are in the image frame (``xVelocity < 0`` for
driving direction 1, the upper road moving -x); frames count from 1; lane ids count the regions
between the lane markings from the top (3 + 3 lanes: 2, 3, 4 upper, 6, 7, 8 lower). A road with a ramp
lists its auxiliary lane as one more lane (3 + 3 lanes and a lower on-ramp: 2, 3, 4 upper, 6, 7, 8, 9
lower); a vehicle on a ramp road outside the outer marking gets the id of the region beyond it (1 on
the upper road, 2 + all lanes + 1 on the lower one) and no left or right lane.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from mtpgo.data.csvio import write_recording_tables
from mtpgo.data.synth.kinematics import crop_tracks
from mtpgo.data.synth.neighbours import NEIGHBOUR_COLUMNS, neighbours
from mtpgo.data.synth.ramps import ROADS, aux_lanes
from mtpgo.data.synth.scenarios import HighwayScenario

__all__ = [
    "HIGHD_RECORDING_META_COLUMNS",
    "HIGHD_TRACKS_COLUMNS",
    "HIGHD_TRACKS_META_COLUMNS",
    "HighdRecording",
    "HighwayGeometry",
    "highd_recording",
    "highway_geometry",
    "write_highd",
]

HIGHD_TRACKS_COLUMNS: tuple[str, ...] = (
    "frame", "id", "x", "y", "width", "height", "xVelocity", "yVelocity", "xAcceleration",
    "yAcceleration", "frontSightDistance", "backSightDistance", "dhw", "thw", "ttc", "precedingXVelocity",
    *NEIGHBOUR_COLUMNS, "laneId",
)  # fmt: skip
HIGHD_TRACKS_META_COLUMNS: tuple[str, ...] = (
    "id", "width", "height", "initialFrame", "finalFrame", "numFrames", "class", "drivingDirection",
    "traveledDistance", "minXVelocity", "maxXVelocity", "meanXVelocity", "minDHW", "minTHW", "minTTC",
    "numLaneChanges",
)  # fmt: skip
HIGHD_RECORDING_META_COLUMNS: tuple[str, ...] = (
    "id", "frameRate", "locationId", "speedLimit", "month", "weekDay", "startTime", "duration",
    "totalDrivenDistance", "totalDrivenTime", "numVehicles", "numCars", "numTrucks", "upperLaneMarkings",
    "lowerLaneMarkings",
)  # fmt: skip
_WEEKDAYS = ("Mon", "Tue", "Wed", "Thu", "Fri", "Sat", "Sun")


@dataclass(frozen=True)
class HighwayGeometry:
    """Where the highway of a scenario lies in the highD image frame [m].

    A road with an on- or off-ramp has one lane more in its markings: the auxiliary lane (acceleration,
    deceleration or weaving lane) outside its slow lane, listed over the whole image as a recording's
    markings are, although the lane exists only between ``aux_spans``.

    Attributes:
        y_top: world y of the image's top edge (image y = ``y_top - world y``).
        length: image extent along x.
        height: image extent along y.
        upper_markings: image y of the upper road's lane markings, top to bottom.
        lower_markings: image y of the lower road's lane markings, top to bottom.
        aux_spans: per road (upper, lower) the image-x spans ``(x0, x1)`` of its auxiliary lanes.
    """

    y_top: float
    length: float
    height: float
    upper_markings: tuple[float, ...]
    lower_markings: tuple[float, ...]
    aux_spans: tuple[tuple[tuple[float, float], ...], tuple[tuple[float, float], ...]] = ((), ())

    @property
    def lanes(self) -> tuple[int, int]:
        """Lanes (regions between markings) of the upper and the lower road."""
        return len(self.upper_markings) - 1, len(self.lower_markings) - 1

    def lane_ids(self, y_image: np.ndarray) -> np.ndarray:
        """HighD ``laneId`` of image ``y`` values: 1 + the number of markings at or above them."""
        markings = np.asarray(self.upper_markings + self.lower_markings)
        return 1 + np.searchsorted(markings, y_image, side="right")


def highway_geometry(scn: HighwayScenario) -> HighwayGeometry:
    """The image frame of ``scn``: road, median and verges, matching the SUMO network's lanes.

    A road with ramps gets its auxiliary lane's outer marking and ``ramp_offset`` more verge, so that
    the ramps' lanes lie inside the image.
    """
    inner, w = scn.median / 2.0, scn.lane_width
    spans = tuple(tuple((a.start, a.end) for a in aux_lanes(scn, road)) for road in range(len(ROADS)))
    n_up, n_low = (scn.lanes + (1 if sp else 0) for sp in spans)
    room_up, room_low = (scn.ramp_offset if sp else 0.0 for sp in spans)
    y_top = inner + n_up * w + room_up + scn.verge
    up = tuple(y_top - (inner + k * w) for k in range(n_up, -1, -1))
    low = tuple(y_top + inner + k * w for k in range(n_low + 1))
    height = y_top + inner + n_low * w + room_low + scn.verge
    image_x = (
        tuple(sorted((round(scn.length - b, 4), round(scn.length - a, 4)) for a, b in spans[0])),
        spans[1],
    )
    return HighwayGeometry(y_top, scn.length, height, up, low, image_x)


@dataclass
class HighdRecording:
    """The three highD tables of one recording."""

    tracks: pd.DataFrame
    tracks_meta: pd.DataFrame
    recording_meta: pd.DataFrame


def _side_lanes(
    lane: np.ndarray, direction: np.ndarray, lanes: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    # upper road lanes 2..n_up+1 (direction 1, left = towards the median = larger id);
    # lower road lanes n_up+3..n_up+n_low+2 (direction 2, left = smaller id)
    n_up, n_low = lanes
    lo = np.where(direction == 1, 2, n_up + 3)
    hi = lo + np.where(direction == 1, n_up, n_low) - 1
    left = np.where(direction == 1, lane + 1, lane - 1)
    right = np.where(direction == 1, lane - 1, lane + 1)
    valid = (lane >= lo) & (lane <= hi)
    left = np.where(valid & (left >= lo) & (left <= hi), left, 0)
    right = np.where(valid & (right >= lo) & (right <= hi), right, 0)
    return left, right


def highd_recording(
    traj: pd.DataFrame,
    labels: dict[str, str],
    scn: HighwayScenario,
    recording_id: int,
    num_frames: int,
    rng: np.random.Generator,
) -> HighdRecording:
    """Turn centre trajectories (world frame, frames from 0) into highD tables.

    Args:
        traj: trajectories as returned by :func:`~mtpgo.data.synth.kinematics.to_trajectories`.
        labels: SUMO vType id -> highD class (``Car``/``Truck``).
        scn: the scenario (geometry).
        recording_id: the highD recording id.
        num_frames: recorded frames; highD frames are 1 .. ``num_frames``.
        rng: draws the cosmetic meta data (month, weekday, start time).
    """
    geo = highway_geometry(scn)
    inside = (traj["x"].to_numpy() >= 0.0) & (traj["x"].to_numpy() <= scn.length)
    inside &= traj["frame"].to_numpy() < num_frames
    t = crop_tracks(traj, inside, first_id=1)
    frame = t["frame"].to_numpy() + 1
    track = t["track"].to_numpy()
    length, width = t["length"].to_numpy(), t["width"].to_numpy()
    xc, yc = t["x"].to_numpy(), geo.y_top - t["y"].to_numpy()
    vx, vy = t["vx"].to_numpy(), -t["vy"].to_numpy()
    ax, ay = t["ax"].to_numpy(), -t["ay"].to_numpy()
    first = np.r_[True, track[1:] != track[:-1]]
    direction = np.where(t["y"].to_numpy() > 0.0, 1, 2)[first][np.cumsum(first) - 1]  # per track
    sign = np.where(direction == 2, 1.0, -1.0)
    lane = geo.lane_ids(yc)
    left, right = _side_lanes(lane, direction, geo.lanes)
    s = sign * xc
    nb = neighbours(frame, lane, s, length, track, left, right)

    # distance headway: ego front to the preceding vehicle's rear, along the driving direction
    has = nb["precedingId"] > 0
    p = _row_of(frame, track, nb["precedingId"])
    dhw = np.where(has, (s[p] - length[p] / 2.0) - (s + length / 2.0), 0.0)
    speed = np.abs(vx)
    thw = np.where(has & (speed > 0), dhw / np.maximum(speed, 1e-9), 0.0)
    closing = speed - np.abs(vx[p])
    ttc = np.where(has & (closing > 0), dhw / np.where(closing > 0, closing, 1.0), 0.0)
    front_sight = np.where(direction == 2, geo.length - xc, xc)
    tracks = pd.DataFrame(
        {
            "frame": frame,
            "id": track,
            "x": xc - length / 2.0,
            "y": yc - width / 2.0,
            "width": length,
            "height": width,
            "xVelocity": vx,
            "yVelocity": vy,
            "xAcceleration": ax,
            "yAcceleration": ay,
            "frontSightDistance": front_sight,
            "backSightDistance": geo.length - front_sight,
            "dhw": dhw,
            "thw": thw,
            "ttc": ttc,
            "precedingXVelocity": np.where(has, vx[p], 0.0),
            **nb,
            "laneId": lane,
        },
        columns=list(HIGHD_TRACKS_COLUMNS),
    )
    meta = _tracks_meta(tracks, t["vtype"].map(labels).to_numpy(), direction, first)
    rec = _recording_meta(meta, geo, scn, recording_id, num_frames, rng)
    return HighdRecording(tracks=tracks, tracks_meta=meta, recording_meta=rec)


def _row_of(frame: np.ndarray, track: np.ndarray, other: np.ndarray) -> np.ndarray:
    """Row index of track ``other`` in the same frame (0 where ``other`` is 0)."""
    span = int(track.max(initial=0)) + 1
    keys = frame.astype(np.int64) * span + track
    order = np.argsort(keys, kind="stable")
    pos = np.searchsorted(keys[order], frame.astype(np.int64) * span + other)
    rows = order[np.minimum(pos, len(order) - 1)]
    return np.where(other > 0, rows, 0)


def _tracks_meta(
    tracks: pd.DataFrame, cls: np.ndarray, direction: np.ndarray, first: np.ndarray
) -> pd.DataFrame:
    xc = tracks["x"] + tracks["width"] / 2.0
    yc = tracks["y"] + tracks["height"] / 2.0
    same = tracks["id"].eq(tracks["id"].shift())
    step = np.where(same, np.hypot(xc.diff(), yc.diff()), 0.0)
    work = tracks.assign(
        step=step,
        speed=tracks["xVelocity"].abs(),
        dhw_v=tracks["dhw"].where(tracks["precedingId"] > 0),
        thw_v=tracks["thw"].where(tracks["precedingId"] > 0),
        ttc_v=tracks["ttc"].where(tracks["ttc"] > 0),
        lc=np.where(same, tracks["laneId"].ne(tracks["laneId"].shift()), False),
    )
    g = work.groupby("id", sort=True)
    meta = pd.DataFrame(
        {
            "id": g["id"].first(),
            "width": g["width"].first(),
            "height": g["height"].first(),
            "initialFrame": g["frame"].min(),
            "finalFrame": g["frame"].max(),
            "numFrames": g["frame"].size(),
            "class": cls[first],
            "drivingDirection": direction[first],
            "traveledDistance": g["step"].sum(),
            "minXVelocity": g["speed"].min(),
            "maxXVelocity": g["speed"].max(),
            "meanXVelocity": g["speed"].mean(),
            "minDHW": g["dhw_v"].min().fillna(-1.0),
            "minTHW": g["thw_v"].min().fillna(-1.0),
            "minTTC": g["ttc_v"].min().fillna(-1.0),
            "numLaneChanges": g["lc"].sum().astype(np.int64),
        },
        columns=list(HIGHD_TRACKS_META_COLUMNS),
    )
    return meta.reset_index(drop=True)


def _recording_meta(
    meta: pd.DataFrame,
    geo: HighwayGeometry,
    scn: HighwayScenario,
    recording_id: int,
    num_frames: int,
    rng: np.random.Generator,
) -> pd.DataFrame:
    frame_rate = 25
    hour, minute = int(rng.integers(7, 18)), int(rng.integers(0, 60))
    row = {
        "id": recording_id,
        "frameRate": frame_rate,
        "locationId": scn.location_id,
        "speedLimit": -1.0 if scn.speed_limit is None else scn.speed_limit,
        "month": f"{int(rng.integers(1, 13)):02d}.{int(rng.integers(2017, 2019))}",
        "weekDay": _WEEKDAYS[int(rng.integers(0, 7))],
        "startTime": f"{hour:02d}:{minute:02d}",
        "duration": num_frames / frame_rate,
        "totalDrivenDistance": float(meta["traveledDistance"].sum()),
        "totalDrivenTime": float(meta["numFrames"].sum()) / frame_rate,
        "numVehicles": len(meta),
        "numCars": int((meta["class"] == "Car").sum()),
        "numTrucks": int((meta["class"] == "Truck").sum()),
        "upperLaneMarkings": ";".join(f"{v:.3f}" for v in geo.upper_markings),
        "lowerLaneMarkings": ";".join(f"{v:.3f}" for v in geo.lower_markings),
    }
    return pd.DataFrame([row], columns=list(HIGHD_RECORDING_META_COLUMNS))


def write_highd(rec: HighdRecording, data_dir: Path, recording_id: int) -> list[Path]:
    """Write ``NN_tracks.csv``, ``NN_tracksMeta.csv`` and ``NN_recordingMeta.csv`` into ``data_dir``."""
    tables = {"tracks": rec.tracks, "tracksMeta": rec.tracks_meta, "recordingMeta": rec.recording_meta}
    return write_recording_tables(tables, data_dir, recording_id, "%.3f")
