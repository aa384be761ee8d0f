"""Road context and the road features of paper Table I.

Frames. Every function here works in the *world frame*: metres, x to the right, **y up** (a right-handed
frame seen from above). Readers convert each data set into it before features are computed:

- highD's native frame is the image frame (x right, y down, metres). The reader maps it to the world
  frame by ``y -> -y`` (positions, velocities, accelerations and the lane markings alike). Driving
  direction 1 (the upper road in the image) then moves along -x with its left side towards -y; driving
  direction 2 (the lower road) moves along +x with its left side towards +y. Both left sides face the
  median, as they should on a drive-on-the-right road.
- rounD's local frame (``xCenter``, ``yCenter``) is already x east, y north: the world frame as is.

Signs. The highway deviations are positive to the *left of travel*, so after the scene frame flip
(travel along +x, y up; see :mod:`mtpgo.data.scenes`) a positive ``d_y`` is a positive scene ``y``
offset from the lane centre.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "HighwayRoad",
    "Road",
    "RoundaboutRoad",
    "highway_features",
    "lane_deviation",
    "road_deviation",
    "road_features",
    "roundabout_features",
    "wrap_angle",
]

DrivingDirection = Literal[1, 2]
FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class HighwayRoad:
    """One driving direction of a straight highway along the world x axis.

    Args:
        lane_markings: world y [m] of every lane marking of this driving direction, outermost ones
            included (``k + 1`` markings for ``k`` lanes), in any order. At least two, all distinct.
        driving_direction: highD's convention: 1 = travel along world -x (upper road of a highD image),
            2 = travel along world +x (lower road).
    """

    lane_markings: tuple[float, ...]
    driving_direction: DrivingDirection

    def __init__(self, lane_markings: Sequence[float], driving_direction: int) -> None:
        markings = tuple(sorted(float(m) for m in lane_markings))
        if len(markings) < 2 or not np.all(np.isfinite(markings)) or len(set(markings)) != len(markings):
            raise ValueError(
                f"lane_markings must hold at least two distinct finite values, got {list(lane_markings)}"
            )
        if driving_direction not in (1, 2):
            raise ValueError(f"driving_direction must be 1 or 2, got {driving_direction!r}")
        object.__setattr__(self, "lane_markings", markings)
        object.__setattr__(self, "driving_direction", driving_direction)

    @property
    def left_sign(self) -> float:
        """+1 if the left of travel is world +y (direction 2), -1 if it is world -y (direction 1)."""
        return 1.0 if self.driving_direction == 2 else -1.0

    @property
    def travel_sign(self) -> float:
        """+1 if travel is along world +x (direction 2), -1 if along -x (direction 1)."""
        return self.left_sign


@dataclass(frozen=True)
class RoundaboutRoad:
    """A roundabout, described by its centre in the world frame.

    Args:
        centre: world (x, y) [m] of the roundabout centre.
    """

    centre: tuple[float, float]

    def __init__(self, centre: Sequence[float]) -> None:
        values = tuple(float(c) for c in centre)
        if len(values) != 2 or not np.all(np.isfinite(values)):
            raise ValueError(f"centre must be two finite numbers (x, y), got {list(centre)}")
        object.__setattr__(self, "centre", values)


Road = HighwayRoad | RoundaboutRoad


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Wrap angles [rad] to (-pi, pi]."""
    a = np.asarray(angle, dtype=np.float64)
    wrapped = np.mod(a + np.pi, 2.0 * np.pi) - np.pi  # [-pi, pi)
    return np.where(wrapped == -np.pi, np.pi, wrapped)


def lane_deviation(y: ArrayLike, road: HighwayRoad) -> FloatArray:
    r"""Lateral deviation ``d_y`` from the centre line of the current lane, in [-1, 1].

    The current lane is the one between the two consecutive markings that bracket ``y`` (the outermost
    lane for a vehicle beyond the outer markings). With that lane's markings :math:`m_i < m_{i+1}`:

    .. math::
        d_y = s \, \mathrm{clip}\left(\frac{y - (m_i + m_{i+1})/2}{(m_{i+1} - m_i)/2}, -1, 1\right)

    with :math:`s` = ``road.left_sign``, so positive is left of travel.

    Args:
        y: world y [m] of the vehicle centre, any shape.
        road: the vehicle's driving direction.

    Returns:
        ``d_y``, same shape as ``y``.
    """
    yy = np.asarray(y, dtype=np.float64)
    m = np.asarray(road.lane_markings, dtype=np.float64)
    lane = np.clip(np.searchsorted(m, yy, side="right") - 1, 0, len(m) - 2)
    lo, hi = m[lane], m[lane + 1]
    d = (yy - 0.5 * (lo + hi)) / (0.5 * (hi - lo))
    return road.left_sign * np.clip(d, -1.0, 1.0)


def road_deviation(y: ArrayLike, road: HighwayRoad) -> FloatArray:
    r"""Lateral deviation ``d_r`` from the road centre, in [-1, 1].

    The road centre lies midway between the outermost markings :math:`m_0 < m_k` of the driving
    direction:

    .. math::
        d_r = s \, \mathrm{clip}\left(\frac{y - (m_0 + m_k)/2}{(m_k - m_0)/2}, -1, 1\right)

    with :math:`s` = ``road.left_sign``, so positive is left of travel (towards the median).

    Args:
        y: world y [m] of the vehicle centre, any shape.
        road: the vehicle's driving direction.

    Returns:
        ``d_r``, same shape as ``y``.
    """
    yy = np.asarray(y, dtype=np.float64)
    lo, hi = road.lane_markings[0], road.lane_markings[-1]
    d = (yy - 0.5 * (lo + hi)) / (0.5 * (hi - lo))
    return road.left_sign * np.clip(d, -1.0, 1.0)


def highway_features(y: ArrayLike, road: HighwayRoad) -> FloatArray:
    """``(d_y, d_r)`` stacked on a new last axis: shape ``y.shape + (2,)``."""
    return np.stack([lane_deviation(y, road), road_deviation(y, road)], axis=-1)


def roundabout_features(xy: ArrayLike, road: RoundaboutRoad) -> FloatArray:
    r"""``(r, theta)`` about the roundabout centre :math:`c`: shape ``xy.shape[:-1] + (2,)``.

    .. math::
        r = \lVert p - c \rVert, \qquad \theta = \operatorname{atan2}(p_y - c_y, p_x - c_x) \in (-\pi, \pi]

    Args:
        xy: world positions [m], shape ``(..., 2)``.
        road: the roundabout.
    """
    p = np.asarray(xy, dtype=np.float64)
    if p.shape[-1:] != (2,):
        raise ValueError(f"xy must have a last axis of size 2, got shape {p.shape}")
    dx = p[..., 0] - road.centre[0]
    dy = p[..., 1] - road.centre[1]
    return np.stack([np.hypot(dx, dy), wrap_angle(np.arctan2(dy, dx))], axis=-1)


def road_features(xy: ArrayLike, road: Road) -> FloatArray:
    """The two road features of Table I for world positions ``xy`` (..., 2): shape (..., 2).

    Highway: ``(d_y, d_r)``; roundabout: ``(r, theta)``.
    """
    p = np.asarray(xy, dtype=np.float64)
    if isinstance(road, HighwayRoad):
        return highway_features(p[..., 1], road)
    return roundabout_features(p, road)
