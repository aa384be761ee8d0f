"""Physical sanity statistics of a recording (real or synthetic): :func:`recording_stats`.

Definitions (all on the world-frame tracks of :mod:`mtpgo.data.readers`; "vehicles" are
:data:`mtpgo.data.formats.VEHICLE_CLASSES`):

- acceleration: ``|a| = hypot(ax, ay)`` of the recorded accelerations, vehicle rows;
- lateral speed: highway ``|vy|`` (world y is across the road); roundabout, the velocity component
  across the vehicle's heading ``|-vx sin(psi) + vy cos(psi)|``; vehicle rows;
- yaw rate: ``wrap(psi(t + 0.2 s) - psi(t)) / 0.2 s`` over rows where the vehicle moves faster than
  1 m/s at both ends (over 0.2 s rather than one frame so that the rounding of recorded headings does not
  dominate);
- position jump: largest ``|p(f + 1) - p(f)|`` between consecutive frames of any track, and the 99th
  percentile of ``|(p(f + 1) - p(f - 1)) * frameRate / 2 - v(f)|`` (positions that disagree with
  velocities);
- gaps and overlaps: oriented boxes (length, width, yaw) of every pair of vehicles present in a frame,
  every ``frame_step`` frames; trailers are left out (they touch their tractor), as are vulnerable road
  users (pedestrians walk in groups). ``min_gap_m`` is the smallest box-to-box distance (0 when
  overlapping) among pairs whose centres are within reach, ``overlaps`` the number of (frame, pair)
  with intersecting boxes.
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mtpgo.data.features import wrap_angle
from mtpgo.data.formats import VEHICLE_CLASSES
from mtpgo.data.readers import Recording
from mtpgo.scene import DT, dataset_spec

__all__ = ["RecordingStats", "box_corners", "box_distance", "format_stats", "recording_stats"]

_MOVING = 1.0  # m/s
_REACH = 5.0  # m beyond touching at which a pair's gap is still measured


@dataclass(frozen=True)
class RecordingStats:
    """Sanity statistics of one recording (units: m, s, m/s, m/s^2, rad/s)."""

    dataset: str
    recording_id: int
    tracks: int
    vehicles: int
    rows: int
    duration_s: float
    speed_max: float
    accel_p50: float
    accel_p95: float
    accel_p99: float
    accel_max: float
    accel_frac_above_3: float
    lat_speed_p95: float
    lat_speed_p99: float
    lat_speed_max: float
    yaw_rate_p95: float
    yaw_rate_p99: float
    yaw_rate_max: float
    max_jump_m: float
    pos_vel_mismatch_p99: float
    min_gap_m: float | None
    overlaps: int

    def as_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-ready)."""
        return asdict(self)


def box_corners(
    xy: NDArray[np.float64], psi: NDArray[np.float64], length: NDArray[np.float64], width: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Corners (..., 4, 2) of oriented boxes centred at ``xy`` (..., 2), counter-clockwise."""
    c, s = np.cos(psi)[..., None], np.sin(psi)[..., None]
    lx = 0.5 * length[..., None] * np.array([1.0, -1.0, -1.0, 1.0])
    ly = 0.5 * width[..., None] * np.array([1.0, 1.0, -1.0, -1.0])
    return np.stack([xy[..., None, 0] + c * lx - s * ly, xy[..., None, 1] + s * lx + c * ly], axis=-1)


def _point_segment(
    p: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]
) -> NDArray[np.float64]:
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-12), 0.0, 1.0)
    dist: NDArray[np.float64] = np.hypot(*np.moveaxis(p - (a + t[..., None] * ab), -1, 0))
    return dist


def box_distance(
    a: NDArray[np.float64], b: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Distance between convex quadrilaterals ``a``, ``b`` (P, 4, 2), and whether they overlap (P,).

    Overlap by the separating-axis test on the four edge normals; the distance is 0 for overlapping
    pairs, else the smallest vertex-to-edge distance either way.
    """
    overlap = np.ones(len(a), dtype=bool)
    for box in (a, b):
        edges = np.roll(box, -1, axis=1) - box  # (P, 4, 2)
        normals = np.stack([-edges[..., 1], edges[..., 0]], -1)  # (P, 4, 2)
        pa = np.einsum("pkd,pjd->pkj", normals, a)  # (P, 4 axes, 4 corners)
        pb = np.einsum("pkd,pjd->pkj", normals, b)
        separated = (pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))
        overlap &= ~separated.any(-1)
    dist = np.full(len(a), np.inf)
    for p, q in ((a, b), (b, a)):
        seg_a, seg_b = q[:, None, :, :], np.roll(q, -1, axis=1)[:, None, :, :]
        d = _point_segment(p[:, :, None, :], seg_a, seg_b)  # (P, 4 points, 4 edges)
        dist = np.minimum(dist, d.reshape(len(a), -1).min(-1))
    return np.where(overlap, 0.0, dist), overlap


def _pct(values: NDArray[np.float64], q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else 0.0


def _gaps(recording: Recording, frame_step: int) -> tuple[float | None, int]:
    tracks = [t for t in recording.tracks if t.agent_class in VEHICLE_CLASSES and t.agent_class != "trailer"]
    if len(tracks) < 2:
        return None, 0
    frames = np.concatenate([t.frames for t in tracks])
    states = np.concatenate([t.states for t in tracks])
    size = np.concatenate([np.tile([t.length, t.width], (len(t.frames), 1)) for t in tracks])
    keep = (frames - frames.min()) % frame_step == 0
    frames, states, size = frames[keep], states[keep], size[keep]
    order = np.argsort(frames, kind="stable")
    frames, states, size = frames[order], states[order], size[order]
    bounds = np.flatnonzero(np.r_[True, frames[1:] != frames[:-1], True])
    min_gap, overlaps = np.inf, 0
    for lo, hi in itertools.pairwise(bounds):
        if hi - lo < 2:
            continue
        xy, half_diag = states[lo:hi, :2], 0.5 * np.hypot(size[lo:hi, 0], size[lo:hi, 1])
        i, j = np.triu_indices(int(hi - lo), k=1)
        near = np.hypot(*(xy[i] - xy[j]).T) < half_diag[i] + half_diag[j] + _REACH
        if not near.any():
            continue
        i, j = i[near], j[near]
        corners = box_corners(xy, states[lo:hi, 6], size[lo:hi, 0], size[lo:hi, 1])
        dist, overlap = box_distance(corners[i], corners[j])
        min_gap, overlaps = min(min_gap, float(dist.min())), overlaps + int(overlap.sum())
    return (None if np.isinf(min_gap) else min_gap), overlaps


def recording_stats(recording: Recording, frame_step: int = 1) -> RecordingStats:
    """Sanity statistics of ``recording`` (definitions in the module docstring).

    Args:
        recording: a recording from :func:`mtpgo.data.readers.read_recording`.
        frame_step: check gaps and overlaps every ``frame_step`` frames (1 = every frame).
    """
    if frame_step < 1:
        raise ValueError(f"frame_step must be >= 1, got {frame_step}")
    rate = recording.frame_rate
    lag = max(1, round(rate * DT))
    vehicles = [t for t in recording.tracks if t.agent_class in VEHICLE_CLASSES]
    veh = np.concatenate([t.states for t in vehicles]) if vehicles else np.zeros((0, 7))
    accel = np.hypot(veh[:, 4], veh[:, 5])
    lat = dataset_spec(recording.dataset).road.lateral_speed(veh)
    yaw, jumps, mismatch = [], [np.zeros(1)], [np.zeros(1)]
    for t in recording.tracks:
        s, f = t.states, t.frames
        step = np.diff(s[:, :2], axis=0)
        jumps.append(np.hypot(*step.T))
        if len(f) > 2:  # central differences: O(dt^2) error on smooth motion
            central = (s[2:, :2] - s[:-2, :2]) * rate / (f[2:] - f[:-2])[:, None]
            mismatch.append(np.hypot(*(central - s[1:-1, 2:4]).T))
        if t.agent_class in VEHICLE_CLASSES and len(f) > lag:
            speed = np.hypot(s[:, 2], s[:, 3])
            moving = (speed[lag:] > _MOVING) & (speed[:-lag] > _MOVING)
            rate_k = wrap_angle(s[lag:, 6] - s[:-lag, 6]) * rate / (f[lag:] - f[:-lag])
            yaw.append(np.abs(rate_k[moving]))
    yaw_all = np.concatenate(yaw) if yaw else np.zeros(0)
    all_frames = np.concatenate([t.frames for t in recording.tracks])
    min_gap, overlaps = _gaps(recording, frame_step)
    return RecordingStats(
        dataset=recording.dataset,
        recording_id=recording.recording_id,
        tracks=len(recording.tracks),
        vehicles=len(vehicles),
        rows=len(all_frames),
        duration_s=float(all_frames.max() - all_frames.min()) / rate,
        speed_max=float(np.hypot(veh[:, 2], veh[:, 3]).max()) if len(veh) else 0.0,
        accel_p50=_pct(accel, 50),
        accel_p95=_pct(accel, 95),
        accel_p99=_pct(accel, 99),
        accel_max=float(accel.max()) if len(accel) else 0.0,
        accel_frac_above_3=float(np.mean(accel > 3.0)) if len(accel) else 0.0,
        lat_speed_p95=_pct(lat, 95),
        lat_speed_p99=_pct(lat, 99),
        lat_speed_max=float(lat.max()) if len(lat) else 0.0,
        yaw_rate_p95=_pct(yaw_all, 95),
        yaw_rate_p99=_pct(yaw_all, 99),
        yaw_rate_max=float(yaw_all.max()) if len(yaw_all) else 0.0,
        max_jump_m=float(np.concatenate(jumps).max()),
        pos_vel_mismatch_p99=_pct(np.concatenate(mismatch[1:]) if len(mismatch) > 1 else np.zeros(0), 99),
        min_gap_m=min_gap,
        overlaps=overlaps,
    )


def format_stats(stats: RecordingStats) -> str:
    """A few human-readable lines for ``mtpgo data report``."""
    d = stats.as_dict()
    gap = "n/a" if stats.min_gap_m is None else f"{stats.min_gap_m:.2f} m"
    return "\n".join(
        [
            f"{d['dataset']} recording {d['recording_id']}: {d['tracks']} tracks ({d['vehicles']} vehicles), "
            f"{d['rows']} rows, {d['duration_s']:.1f} s",
            f"  |a|      p50 {d['accel_p50']:.2f}  p95 {d['accel_p95']:.2f}  p99 {d['accel_p99']:.2f}  "
            f"max {d['accel_max']:.2f} m/s^2  (>3: {100 * d['accel_frac_above_3']:.2f} %)",
            f"  |v_lat|  p95 {d['lat_speed_p95']:.2f}  p99 {d['lat_speed_p99']:.2f}  "
            f"max {d['lat_speed_max']:.2f} m/s",
            f"  |yaw'|   p95 {d['yaw_rate_p95']:.3f}  p99 {d['yaw_rate_p99']:.3f}  "
            f"max {d['yaw_rate_max']:.3f} rad/s",
            f"  speed max {d['speed_max']:.1f} m/s, max jump {d['max_jump_m']:.2f} m/frame, "
            f"pos/vel mismatch p99 {d['pos_vel_mismatch_p99']:.2f} m/s",
            f"  min vehicle gap {gap}, overlaps {d['overlaps']}",
        ]
    )
