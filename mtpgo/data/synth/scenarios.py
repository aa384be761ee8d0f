"""Scenario descriptions for the SUMO traffic generator: geometry, demand and vehicle classes.

Every number that shapes a synthetic recording lives in one of these frozen dataclasses, with a default
that gives highD-like (highway) or rounD-like (roundabout) traffic. Change a field with
:func:`dataclasses.replace` to get another site, another demand or another class mix.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from mtpgo.data.synth.vehicles import HIGHWAY_TYPES, ROUNDABOUT_TYPES, VehicleType

__all__ = [
    "HIGHWAY_TYPES",
    "ROUNDABOUT_TYPES",
    "SCENARIOS",
    "HighwayScenario",
    "Incident",
    "OffRamp",
    "OnRamp",
    "RoundaboutScenario",
    "Scenario",
    "VehicleType",
    "get_scenario",
]


@dataclass(frozen=True)
class OnRamp:
    """An on-ramp that joins a road through an acceleration lane inside the recorded section.

    Positions are along the driving direction, from where the road enters the recorded section.

    Args:
        start: where the acceleration lane begins (the ramp joins) [m].
        length: acceleration lane length [m]; at its end the lane stops and its vehicles must merge.
        flow: ramp demand [veh/h].
    """

    start: float
    length: float
    flow: float


@dataclass(frozen=True)
class OffRamp:
    """An off-ramp that leaves a road from a deceleration lane inside the recorded section.

    Args:
        end: where the deceleration lane ends (the ramp leaves), along the driving direction [m].
        length: deceleration lane length [m].
        share: fraction of the road's demand that takes the off-ramp.
    """

    end: float
    length: float
    share: float


@dataclass(frozen=True)
class Incident:
    """A vehicle that breaks down on a lane of the recorded section and stands there for a while.

    It enters the lead-in like any other vehicle, moves to its lane and stops (a SUMO ``<stop>``), so
    that the traffic behind it must merge around it: a moving bottleneck that becomes a fixed one.

    Args:
        road: 0 upper road, 1 lower road.
        lane: main lane counted from the slow lane (0) towards the median.
        position: where it stops, along the driving direction from where the road enters the recorded
            section [m].
        depart: when it enters the lead-in, in seconds after recording starts (negative: during the
            warm-up).
        duration: how long it stands [s].
    """

    road: int
    lane: int
    position: float
    depart: float
    duration: float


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
        lead_out_lanes: lanes of the lead-out edges (``None``: ``lanes``); fewer makes a lane drop
            just downstream of the recorded section, a merge bottleneck.
        road_speed: SUMO edge speed [m/s]; desired speeds are ``speedFactor`` times this.
        speed_limit: speed limit written to the recording meta [m/s], ``None`` for none (written -1).
        flow: demand per direction (upper road, lower road) [veh/h].
        vehicle_types: the vehicle classes and their shares.
        location_id: highD ``locationId`` written to the recording meta.
        warmup: simulated seconds before recording starts (fills the road).
        lateral_resolution: SUMO sublane resolution [m].
        on_ramps: per road (upper, lower) its on-ramp or ``None``.
        off_ramps: per road (upper, lower) its off-ramp or ``None``. An on-ramp's acceleration lane and
            an off-ramp's deceleration lane closer than ``weave_gap`` become one auxiliary lane.
        ramp_speed: SUMO speed of the ramp roads [m/s] (the auxiliary lanes have ``road_speed``).
        ramp_offset: lateral distance between a ramp and its auxiliary lane where the ramp curve
            starts (on-ramp) or ends (off-ramp) [m].
        ramp_curve: length along the road of the S-curve between ramp and auxiliary lane [m].
        ramp_lead: straight ramp road before an on-ramp's curve and after an off-ramp's [m].
        weave_gap: smallest road length between an acceleration and a deceleration lane [m].
        incident: a broken-down vehicle, or ``None``.
    """

    kind: Literal["highway"] = "highway"
    length: float = 420.0
    lanes: int = 3
    lane_width: float = 3.75
    median: float = 3.0
    verge: float = 3.0
    lead_in: float = 400.0
    lead_out: float = 100.0
    lead_out_lanes: int | None = None
    road_speed: float = 130.0 / 3.6
    speed_limit: float | None = None
    flow: tuple[float, float] = (1600.0, 1600.0)
    vehicle_types: tuple[VehicleType, ...] = HIGHWAY_TYPES
    location_id: int = 1
    warmup: float = 60.0
    lateral_resolution: float = 0.5
    on_ramps: tuple[OnRamp | None, OnRamp | None] = (None, None)
    off_ramps: tuple[OffRamp | None, OffRamp | None] = (None, None)
    ramp_speed: float = 70.0 / 3.6
    ramp_offset: float = 6.0
    ramp_curve: float = 90.0
    ramp_lead: float = 200.0
    weave_gap: float = 40.0
    incident: Incident | None = None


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
