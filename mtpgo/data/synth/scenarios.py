"""Scenario descriptions for the SUMO traffic generator: geometry, demand and vehicle classes.

Every number that shapes a synthetic recording lives in one of these frozen dataclasses, with a default
that gives highD-like (highway) or rounD-like (roundabout) traffic. Change a field with
:func:`dataclasses.replace` to get another site, another demand or another class mix.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

__all__ = [
    "HIGHWAY_TYPES",
    "ROUNDABOUT_TYPES",
    "SCENARIOS",
    "HighwayScenario",
    "RoundaboutScenario",
    "Scenario",
    "VehicleType",
    "get_scenario",
]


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


@dataclass(frozen=True)
class HighwayScenario:
    """A straight highway with ``lanes`` lanes per direction, both directions, as in highD.

    The recorded section (the image) is ``length`` metres long; SUMO simulates ``lead_in`` metres
    upstream of it (vehicles enter the image at speed, after settling) and ``lead_out`` downstream.
    Direction 2 (lower road in the image) moves +x, direction 1 (upper road) moves -x, both drive on the
    right, so each road's slow lane is the outermost one.

    Args:
        length: recorded section length [m].
        lanes: lanes per direction.
        lane_width: lane width [m].
        median: gap between the two roads' inner lane markings [m].
        verge: asphalt/grass strip drawn outside each road in the image [m].
        lead_in: simulated road upstream of the recorded section [m].
        lead_out: simulated road downstream of the recorded section [m].
        road_speed: SUMO edge speed [m/s]; desired speeds are ``speedFactor`` times this.
        speed_limit: speed limit written to the recording meta [m/s], ``None`` for none (written -1).
        flow: demand per direction (upper road, lower road) [veh/h].
        vehicle_types: the vehicle classes and their shares.
        location_id: highD ``locationId`` written to the recording meta.
        warmup: simulated seconds before recording starts (fills the road).
        lateral_resolution: SUMO sublane resolution [m].
    """

    kind: Literal["highway"] = "highway"
    length: float = 420.0
    lanes: int = 3
    lane_width: float = 3.75
    median: float = 3.0
    verge: float = 3.0
    lead_in: float = 400.0
    lead_out: float = 100.0
    road_speed: float = 130.0 / 3.6
    speed_limit: float | None = None
    flow: tuple[float, float] = (1600.0, 1600.0)
    vehicle_types: tuple[VehicleType, ...] = HIGHWAY_TYPES
    location_id: int = 1
    warmup: float = 60.0
    lateral_resolution: float = 0.5


@dataclass(frozen=True)
class RoundaboutScenario:
    """A single-lane roundabout with straight arms, as in rounD.

    The ring (counter-clockwise, right-hand traffic) has outer diameter ``diameter``; each arm carries
    one entry and one exit lane. The recorded area (the image) is the square of half-size
    ``ring radius + visible_arm`` around the centre; SUMO simulates ``arm_length`` metres of each arm so
    that queues can form out of view. Demand: ``arm_flow[i]`` vehicles per hour enter on arm ``i`` and
    leave by the arm reached after ``k`` quarter turns with probability ``turn_probs[k-1]`` (right,
    straight, left, U-turn for four arms).

    Args:
        diameter: outer diameter of the ring [m].
        ring_lane_width: ring lane width [m] (one lane: multi-lane rings gridlock).
        arm_angles: arm directions [deg, CCW from east].
        arm_length: simulated length of each arm [m].
        visible_arm: arm length inside the recorded area, measured from the ring [m].
        lane_width: arm lane width [m].
        splitter_island: width of the island between an arm's entry and exit lanes [m].
        flare: radial distance from the ring centre line within which entry/exit lanes curve [m].
        arm_spread: angle between an arm's axis and the points where its exit (before) and entry
            (after) meet the ring [deg].
        entry_angle: angle between the entry/exit paths and the ring tangent where they meet [deg].
        curve_lat_accel: lateral acceleration that sets the speed on entry/exit curves and junction
            turns [m/s^2].
        arm_speed: SUMO speed on the arms [m/s].
        ring_speed: SUMO speed on the ring [m/s].
        speed_limit: speed limit written to the recording meta [m/s].
        arm_flow: entering demand per arm [veh/h].
        turn_probs: exit choice by number of arms passed (right, straight, left, U-turn).
        vehicle_types: the classes and their shares.
        location_id: rounD ``locationId``.
        lat_location: latitude written to the recording meta [deg].
        lon_location: longitude written to the recording meta [deg].
        utm_origin: (x, y) UTM coordinates of the image's upper-left corner [m].
        ortho_px_to_meter: rounD ``orthoPxToMeter``; the background image is stored down-scaled by
            ``image_scale`` as in rounD, so one image pixel is ``ortho_px_to_meter * image_scale`` m.
        image_scale: down-scaling factor of the background image (rounD: 10).
        warmup: simulated seconds before recording starts.
        lateral_resolution: SUMO sublane resolution [m]; None (default) keeps every vehicle on its lane
            centre line: with one lane everywhere there are no lane changes, and the sublane model lets
            narrow vehicles wander laterally in the wide ring lane, which SUMO resolves in jumps.
    """

    kind: Literal["roundabout"] = "roundabout"
    diameter: float = 44.0
    ring_lane_width: float = 4.5
    arm_angles: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0)
    arm_length: float = 150.0
    visible_arm: float = 45.0
    lane_width: float = 3.5
    splitter_island: float = 2.0
    flare: float = 14.0
    arm_spread: float = 22.0
    entry_angle: float = 75.0
    curve_lat_accel: float = 1.5
    arm_speed: float = 50.0 / 3.6
    ring_speed: float = 20.0 / 3.6
    speed_limit: float = 50.0 / 3.6
    arm_flow: tuple[float, ...] = (400.0, 300.0, 400.0, 300.0)
    turn_probs: tuple[float, ...] = (0.3, 0.45, 0.22, 0.03)
    vehicle_types: tuple[VehicleType, ...] = ROUNDABOUT_TYPES
    location_id: int = 0
    lat_location: float = 58.3975
    lon_location: float = 15.5744
    utm_origin: tuple[float, float] = (533410.0, 6472880.0)
    ortho_px_to_meter: float = 0.01
    image_scale: int = 10
    warmup: float = 60.0
    lateral_resolution: float | None = None

    @property
    def ring_radius(self) -> float:
        """Radius of the ring lane's centre line [m]."""
        return self.diameter / 2.0 - self.ring_lane_width / 2.0

    @property
    def half_extent(self) -> float:
        """Half side of the square recorded area, centred on the roundabout [m]."""
        return self.diameter / 2.0 + self.visible_arm


Scenario = HighwayScenario | RoundaboutScenario

# scenario name -> default scenario
SCENARIOS: dict[str, Scenario] = {
    "highway": HighwayScenario(),
    "roundabout": RoundaboutScenario(),
}


def get_scenario(name: str) -> Scenario:
    """Return the default scenario called ``name``.

    Raises:
        ValueError: ``name`` is not a registered scenario; the message lists the valid ones.
    """
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; valid: {', '.join(sorted(SCENARIOS))}")
    return SCENARIOS[name]
