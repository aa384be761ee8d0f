r"""Estimate a roundabout's centre from the trajectories that circle it.

A vehicle on the ring moves on a circle about the centre, so its instantaneous centre of curvature is
the roundabout centre. With speed :math:`v`, course :math:`\chi = \operatorname{atan2}(v_y, v_x)`, course
rate :math:`\dot\chi` and left normal :math:`n = (-\sin\chi, \cos\chi)`, the centre of curvature is

.. math::
    c = p + \frac{v}{\dot\chi}\, n .

Samples of vehicles moving faster than 2 m/s with a turning radius of 5-60 m are kept, of the dominant
turning sense (counter-clockwise where traffic keeps right); the estimate is the coordinate-wise median of
their centres of curvature, refined once on the samples within 10 m of it. Entry and exit curves turn the
other way or scatter their centres, and the median ignores them.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from mtpgo.data.errors import DataFormatError
from mtpgo.data.features import wrap_angle
from mtpgo.data.formats import VEHICLE_CLASSES

__all__ = ["DEFAULT_RING_RADIUS", "RING_HALF_WIDTH", "estimate_centre", "estimate_ring"]

log = logging.getLogger(__name__)

_MIN_SPEED = 2.0  # m/s
_RADIUS_RANGE = (5.0, 60.0)  # m
_REFINE_RADIUS = 10.0  # m
_MIN_SAMPLES = 20
_LAG = 5  # frames between the samples used for the course rate
# ring estimate: samples moving along the ring (counter-clockwise) within this share of their speed
_TANGENTIAL = 0.97
RING_HALF_WIDTH = 2.4  # m, half a single-lane ring (the corpus draws 4.0-5.5 m rings)
DEFAULT_RING_RADIUS = 19.0  # m, centre line taken when nothing circles (the corpus's median ring)


class _TrackLike(Protocol):
    @property
    def frames(self) -> NDArray[np.int64]: ...
    @property
    def states(self) -> NDArray[np.float64]: ...
    @property
    def agent_class(self) -> str: ...


def _curvature_centres(
    track: _TrackLike, frame_rate: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Centres of curvature (K, 2) and the sign of the course rate (K,) of one track."""
    s, f = track.states, track.frames
    if len(f) <= 2 * _LAG:
        return np.empty((0, 2)), np.empty(0)
    course = np.arctan2(s[:, 3], s[:, 2])
    speed = np.hypot(s[:, 2], s[:, 3])
    mid = slice(_LAG, len(f) - _LAG)
    dt = (f[2 * _LAG :] - f[: -2 * _LAG]) / frame_rate
    rate = wrap_angle(course[2 * _LAG :] - course[: -2 * _LAG]) / dt
    v, chi, p = speed[mid], course[mid], s[mid, :2]
    with np.errstate(divide="ignore", invalid="ignore"):
        radius = v / np.abs(rate)
    keep = (v > _MIN_SPEED) & (radius > _RADIUS_RANGE[0]) & (radius < _RADIUS_RANGE[1])
    normal = np.stack([-np.sin(chi), np.cos(chi)], axis=1)
    centres = p + (v / np.where(rate == 0, np.inf, rate))[:, None] * normal
    return centres[keep], np.sign(rate[keep])


def estimate_centre(tracks: Sequence[_TrackLike], frame_rate: float, source: Path) -> tuple[float, float]:
    """The roundabout centre (x, y) [m] estimated from the vehicle ``tracks`` of a recording.

    Args:
        tracks: the recording's tracks (world frame); only vehicle classes are used.
        frame_rate: frames per second.
        source: the tracks file, named in the error.

    Raises:
        DataFormatError: too few vehicles turn on a circle to estimate the centre.
    """
    parts = [_curvature_centres(t, frame_rate) for t in tracks if t.agent_class in VEHICLE_CLASSES]
    centres = np.concatenate([c for c, _ in parts]) if parts else np.empty((0, 2))
    signs = np.concatenate([s for _, s in parts]) if parts else np.empty(0)
    if len(centres):
        dominant = 1.0 if (signs > 0).sum() >= (signs < 0).sum() else -1.0
        centres = centres[signs == dominant]
    if len(centres) < _MIN_SAMPLES:
        raise DataFormatError(
            source,
            f"cannot estimate the roundabout centre: only {len(centres)} circling samples; "
            "pass --centre X,Y or write locations.json next to the recordings",
        )
    est = np.median(centres, axis=0)
    near = centres[np.hypot(*(centres - est).T) < _REFINE_RADIUS]
    if len(near) >= _MIN_SAMPLES:
        est = np.median(near, axis=0)
    log.info(
        "%s: roundabout centre estimated at (%.2f, %.2f) from %d samples", source.name, *est, len(centres)
    )
    return float(est[0]), float(est[1])


def estimate_ring(
    xy: NDArray[np.float64], velocity: NDArray[np.float64], centre: tuple[float, float], min_samples: int = 1
) -> tuple[float, float, bool]:
    """``(inner_radius, outer_radius, found)`` of the ring about ``centre`` from observed motion.

    Samples ``xy`` (K, 2) [m] with velocities (K, 2) [m/s] that move faster than 2 m/s, lie 5-60 m
    from the centre and travel counter-clockwise along the circle through them (the tangential share
    of the velocity at least 0.97) are on the ring; its centre line is their median distance to the
    centre, and the ring is :data:`RING_HALF_WIDTH` to either side. With fewer than ``min_samples``
    such samples the centre line is :data:`DEFAULT_RING_RADIUS` and ``found`` is False.
    """
    d = np.asarray(xy, dtype=np.float64).reshape(-1, 2) - np.asarray(centre, dtype=np.float64)
    v = np.asarray(velocity, dtype=np.float64).reshape(-1, 2)
    r = np.hypot(d[:, 0], d[:, 1])
    speed = np.hypot(v[:, 0], v[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        tangential = (d[:, 0] * v[:, 1] - d[:, 1] * v[:, 0]) / (r * speed)  # CCW share of the speed
    on = (speed > _MIN_SPEED) & (r > _RADIUS_RANGE[0]) & (r < _RADIUS_RANGE[1]) & (tangential > _TANGENTIAL)
    found = int(on.sum()) >= max(1, min_samples)
    ring = float(np.median(r[on])) if found else DEFAULT_RING_RADIUS
    ring = max(ring, RING_HALF_WIDTH + 1.0)
    return ring - RING_HALF_WIDTH, ring + RING_HALF_WIDTH, found
