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

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from typing_extensions import override

from mtpgo.data.roadbase import FloatArray, RoadBase

__all__ = [
    "HighwayRoad",
    "Road",
    "RoadBase",
    "RoundaboutRoad",
    "highway_features",
    "lane_deviation",
    "ring_features",
    "road_deviation",
    "road_features",
    "roundabout_features",
    "wrap_angle",
]

DrivingDirection = Literal[1, 2]


@dataclass(frozen=True)
class HighwayRoad(RoadBase):
    """One driving direction of a straight highway along the world x axis.

    Args:
        lane_markings: world y [m] of every lane marking of this driving direction, outermost ones
            included (``k + 1`` markings for ``k`` lanes), in any order. At least two, all distinct.
        driving_direction: highD's convention: 1 = travel along world -x (upper road of a highD image),
            2 = travel along world +x (lower road).
    """

    wire_type: ClassVar[str] = "highway"
    contexts: ClassVar[tuple[str, ...]] = ("lanes",)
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

    @override
    def scene_turn(self, origin: tuple[float, float], context: str | None) -> tuple[bool, float]:
        """Direction 1 is turned by 180 degrees (``flip``) so that travel is along +x."""
        self.check_context(context)
        return self.driving_direction == 1, 0.0

    @property
    def fallback_heading(self) -> float:
        """The driving direction's heading: pi for direction 1, 0 for direction 2."""
        return float(np.pi) if self.driving_direction == 1 else 0.0

    def features(self, xy: ArrayLike, context: str | None = None) -> FloatArray:
        """``lanes``: ``(d_y, d_r)`` (:func:`highway_features`)."""
        self.check_context(context)
        return highway_features(np.asarray(xy, dtype=np.float64)[..., 1], self)

    @classmethod
    def lateral_speed(cls, states: NDArray[np.float64]) -> FloatArray:
        """The road runs along world x: |vy|."""
        return np.abs(states[..., 3])

    @override
    def to_json(self) -> dict[str, Any]:
        return {"lane_markings": list(self.lane_markings), "driving_direction": self.driving_direction}

    @classmethod
    @override
    def from_json(cls, fields: Mapping[str, Any], y_sign: float = 1.0) -> HighwayRoad:
        return cls([y_sign * float(m) for m in fields["lane_markings"]], int(fields["driving_direction"]))


@dataclass(frozen=True)
class RoundaboutRoad(RoadBase):
    """A roundabout, described by its centre and (for the ``ring`` context) its ring, world frame.

    Args:
        centre: world (x, y) [m] of the roundabout centre.
        inner_radius: radius [m] of the central island's edge (the ring's inner edge), or ``None``.
        outer_radius: radius [m] of the ring's outer edge, or ``None``; given together with
            ``inner_radius``.
    """

    wire_type: ClassVar[str] = "roundabout"
    contexts: ClassVar[tuple[str, ...]] = ("centre", "ring")
    centre: tuple[float, float]
    inner_radius: float | None = None
    outer_radius: float | None = None

    def __init__(
        self, centre: Sequence[float], inner_radius: float | None = None, outer_radius: float | None = None
    ) -> None:
        values = tuple(float(c) for c in centre)
        if len(values) != 2 or not np.all(np.isfinite(values)):
            raise ValueError(f"centre must be two finite numbers (x, y), got {list(centre)}")
        if (inner_radius is None) != (outer_radius is None):
            raise ValueError("inner_radius and outer_radius go together: give both or neither")
        if inner_radius is not None and outer_radius is not None:
            inner, outer = float(inner_radius), float(outer_radius)
            if not (np.isfinite(inner) and np.isfinite(outer) and 0.0 <= inner < outer):
                raise ValueError(
                    f"ring radii must be finite with 0 <= inner < outer, got {inner_radius}, {outer_radius}"
                )
            inner_radius, outer_radius = inner, outer
        object.__setattr__(self, "centre", values)
        object.__setattr__(self, "inner_radius", inner_radius)
        object.__setattr__(self, "outer_radius", outer_radius)

    @property
    def ring_radius(self) -> float | None:
        """Radius [m] of the ring's centre line, ``None`` when the ring is not known."""
        if self.inner_radius is None or self.outer_radius is None:
            return None
        return 0.5 * (self.inner_radius + self.outer_radius)

    def with_ring(self, inner_radius: float, outer_radius: float) -> RoundaboutRoad:
        """This roundabout with the given ring."""
        return type(self)(self.centre, inner_radius, outer_radius)

    def scene_turn(self, origin: tuple[float, float], context: str | None) -> tuple[bool, float]:
        """``(flip, rotation)`` of the scene frame of a target at world ``origin``.

        ``centre``: translated only; ``ring``: +x along counter-clockwise travel at the target's
        bearing, the centre towards +y.
        """
        if self.check_context(context) != "ring":
            return False, 0.0
        bearing = np.arctan2(origin[1] - self.centre[1], origin[0] - self.centre[0])
        return False, float(wrap_angle(bearing + 0.5 * np.pi))

    def features(self, xy: ArrayLike, context: str | None = None) -> FloatArray:
        """``centre``: ``(r, theta)`` (:func:`roundabout_features`); ``ring``: ``(r, d_ring)``."""
        if self.check_context(context) == "ring":
            return ring_features(xy, self)
        return roundabout_features(xy, self)

    def completed(self, context: str, states: NDArray[np.float64]) -> tuple[RoundaboutRoad, tuple[str, ...]]:
        """The ``ring`` context without ring radii: the ring estimated from the agents circling it."""
        if context != "ring" or self.ring_radius is not None:
            return self, ()
        from mtpgo.data.centre import estimate_ring  # here: centre.py imports this module

        inner, outer, _ = estimate_ring(states[:, 0:2], states[:, 2:4], self.centre)
        return self.with_ring(inner, outer), ("ring",)

    @override
    def to_json(self) -> dict[str, Any]:
        ring = (
            {}
            if self.inner_radius is None
            else {"inner_radius": self.inner_radius, "outer_radius": self.outer_radius}
        )
        return {"centre": list(self.centre)} | ring

    @classmethod
    @override
    def from_json(cls, fields: Mapping[str, Any], y_sign: float = 1.0) -> RoundaboutRoad:
        cx, cy = fields["centre"]
        return cls((float(cx), y_sign * float(cy)), fields.get("inner_radius"), fields.get("outer_radius"))


Road = RoadBase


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


def ring_features(xy: ArrayLike, road: RoundaboutRoad) -> FloatArray:
    r"""``(r, d_ring)``: distance to the centre and signed offset from the ring's centre line [m].

    .. math::
        r = \lVert p - c \rVert, \qquad d_{ring} = r - \tfrac{1}{2}(r_{inner} + r_{outer})

    positive outside the ring's centre line. Shape ``xy.shape[:-1] + (2,)``.

    Raises:
        ValueError: the road has no ring radii.
    """
    ring = road.ring_radius
    if ring is None:
        raise ValueError("the ring context needs the roundabout's inner_radius and outer_radius")
    r = roundabout_features(xy, road)[..., 0]
    return np.stack([r, r - ring], axis=-1)


def road_features(xy: ArrayLike, road: Road, context: str | None = None) -> FloatArray:
    """The two road features of ``context`` for world positions ``xy`` (..., 2): shape (..., 2).

    ``lanes`` (highway): ``(d_y, d_r)``; ``centre`` (roundabout): ``(r, theta)``; ``ring``
    (roundabout): ``(r, d_ring)``. ``None`` takes the road's paper context (lanes or centre).
    """
    return road.features(xy, context)
