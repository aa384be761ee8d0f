"""Vehicle classes of the synthetic traffic.

SUMO vehicle/driver parameters per class, and the default class mixes of the highway (highD: Car,
Truck) and roundabout (rounD classes) scenarios.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

__all__ = ["HIGHWAY_TYPES", "ROUNDABOUT_TYPES", "VehicleType"]


@dataclass(frozen=True)
class VehicleType:
    """One vehicle class of a scenario and the SUMO driver/vehicle parameters that make it up.

    Each recording draws ``variants`` SUMO vTypes per class, each with its own length and width drawn
    uniformly from the given ranges, so that a class is not one rigid box. Desired speeds are
    heterogeneous through SUMO's ``speedFactor`` distribution: a vehicle's desired speed is
    ``min(max_speed, f * road_speed)`` with ``f ~ N(speed_factor_mean, speed_factor_dev)`` clipped to
    ``speed_factor_range``.

    Args:
        name: SUMO vType id prefix (also the key of the class in the scenario).
        label: class name written to the recording (highD ``Car``/``Truck``, rounD ``car``, ``van``, ...).
        vclass: SUMO ``vClass`` (``passenger``, ``truck``, ``bus``, ``motorcycle``, ``bicycle``, ...).
        share: fraction of the demand of this class (shares are normalised over the scenario's types).
        length: (min, max) vehicle length [m].
        width: (min, max) vehicle width [m].
        accel: maximum acceleration [m/s^2].
        decel: comfortable deceleration [m/s^2].
        emergency_decel: physical maximum deceleration [m/s^2].
        max_speed: vehicle maximum speed [m/s].
        speed_factor_mean: mean of the desired-speed factor relative to the road speed.
        speed_factor_dev: standard deviation of that factor.
        speed_factor_range: clipping range of that factor.
        min_gap: standstill gap to the leader [m].
        tau: desired time headway [s].
        max_speed_lat: maximum lateral speed of the sublane model [m/s].
        lc_accel_lat: maximum lateral acceleration of the sublane model [m/s^2].
        lat_alignment: preferred lateral alignment in the lane (SUMO ``latAlignment``).
        variants: number of SUMO vTypes drawn for this class per recording.
        lc_params: further SUMO lane-change attributes as ``(name, value)`` pairs (e.g.
            ``lcAssertive``), written to the vType as they are; empty keeps SUMO's defaults.
    """

    name: str
    label: str
    vclass: str
    share: float
    length: tuple[float, float]
    width: tuple[float, float]
    accel: float = 2.0
    decel: float = 3.0
    emergency_decel: float = 8.0
    max_speed: float = 55.0
    speed_factor_mean: float = 1.0
    speed_factor_dev: float = 0.1
    speed_factor_range: tuple[float, float] = (0.7, 1.3)
    min_gap: float = 2.5
    tau: float = 1.2
    max_speed_lat: float = 1.0
    lc_accel_lat: float = 0.8
    lat_alignment: str = "center"
    variants: int = 4
    lc_params: tuple[tuple[str, float], ...] = ()


HIGHWAY_TYPES: tuple[VehicleType, ...] = (
    VehicleType(
        name="car",
        label="Car",
        vclass="passenger",
        share=0.8,
        length=(3.9, 5.2),
        width=(1.7, 2.0),
        accel=2.0,
        decel=3.0,
        speed_factor_mean=0.95,
        speed_factor_dev=0.12,
        speed_factor_range=(0.65, 1.35),
        tau=1.1,
        max_speed_lat=1.0,
        lc_accel_lat=0.8,
    ),
    VehicleType(
        name="truck",
        label="Truck",
        vclass="truck",
        share=0.2,
        length=(9.0, 18.0),
        width=(2.4, 2.6),
        accel=0.8,
        decel=2.5,
        emergency_decel=6.0,
        max_speed=27.0,
        speed_factor_mean=0.65,
        speed_factor_dev=0.04,
        speed_factor_range=(0.55, 0.75),
        tau=1.6,
        max_speed_lat=0.6,
        lc_accel_lat=0.4,
        variants=3,
    ),
)

# roundabout desired speeds are narrower than on highways: SUMO does not slow down for the curvature
# of normal lanes, so the ring and curve speeds (set from a lateral acceleration) must not be exceeded
# by much
_ROUND_CAR = VehicleType(
    "car",
    "car",
    "passenger",
    0.78,
    (3.8, 5.0),
    (1.7, 2.0),
    speed_factor_dev=0.07,
    speed_factor_range=(0.85, 1.12),
)
_ROUND_HEAVY = replace(
    _ROUND_CAR, accel=1.0, decel=2.5, emergency_decel=6.0, speed_factor_mean=0.9, tau=1.5, variants=2
)
ROUNDABOUT_TYPES: tuple[VehicleType, ...] = (
    _ROUND_CAR,
    replace(
        _ROUND_CAR,
        name="van",
        label="van",
        vclass="delivery",
        share=0.08,
        length=(5.0, 6.5),
        width=(1.9, 2.2),
        accel=1.6,
    ),
    replace(
        _ROUND_HEAVY,
        name="truck",
        label="truck",
        vclass="truck",
        share=0.04,
        length=(8.0, 11.0),
        width=(2.4, 2.6),
    ),
    replace(
        _ROUND_HEAVY,
        name="bus",
        label="bus",
        vclass="bus",
        share=0.02,
        length=(11.0, 12.5),
        width=(2.5, 2.55),
    ),
    replace(
        _ROUND_CAR,
        name="motorcycle",
        label="motorcycle",
        vclass="motorcycle",
        share=0.03,
        length=(1.9, 2.3),
        width=(0.7, 0.9),
        accel=2.5,
        decel=3.5,
        variants=2,
    ),
    replace(
        _ROUND_CAR,
        name="bicycle",
        label="bicycle",
        vclass="bicycle",
        share=0.05,
        length=(1.6, 1.9),
        width=(0.6, 0.7),
        accel=1.0,
        decel=2.0,
        emergency_decel=4.0,
        max_speed=6.5,
        speed_factor_mean=0.8,
        speed_factor_dev=0.1,
        speed_factor_range=(0.55, 1.0),
        min_gap=1.0,
        tau=1.0,
        variants=2,
    ),
)
