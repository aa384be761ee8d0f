"""Site randomisation: every recording draws its own road and its own traffic from documented ranges.

A *site family* (:data:`SITE_FAMILIES`) is a road type and a table of ranges; :func:`draw_site` turns
one random generator into one :class:`~mtpgo.data.synth.scenarios.Scenario`, so that every drawn value
is a scenario field and lands in ``synth.json`` with the rest of the parameters. The ``-out`` families
lie outside the training ranges (more arms, bigger rings, more lanes, lower speeds) for the out-of-range
test sets of the leave-site-out protocol (``docs/corpus.md``).

Ranges are ``(low, high)`` for uniform draws and tuples of choices for discrete ones. What the
generator cannot build yet (two-lane or flared entries) is not in the tables; the highway's stop-and-go
waves come from a lane drop just downstream of the recorded section (a merge bottleneck that queues
back into it when the demand exceeds its capacity), from the merges at on-ramps and from incidents (a
broken-down vehicle blocking a lane for a while).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Final

import numpy as np

from mtpgo.data.synth.scenarios import (
    HighwayScenario,
    Incident,
    OffRamp,
    OnRamp,
    RoundaboutScenario,
    Scenario,
)
from mtpgo.data.synth.vehicles import HIGHWAY_TYPES, ROUNDABOUT_TYPES, VehicleType

__all__ = [
    "SITE_FAMILIES",
    "DriverRanges",
    "HighwayRanges",
    "RoundaboutRanges",
    "SiteFamily",
    "draw_site",
    "site_rngs",
]

Range = tuple[float, float]


@dataclass(frozen=True)
class DriverRanges:
    """Per-site driver heterogeneity: factors on every class's parameters and SUMO lane-change knobs.

    Args:
        tau_factor: factor on the desired time headway ``tau``.
        accel_factor: factor on the maximum acceleration and the comfortable deceleration.
        speed_dev_factor: factor on the spread of the desired-speed factor.
        lc_speed_gain: SUMO ``lcSpeedGain`` (eagerness to change lanes for speed).
        lc_cooperative: SUMO ``lcCooperative`` (willingness to make room for mergers).
        lc_assertive: SUMO ``lcAssertive`` (acceptance of small gaps).
    """

    tau_factor: Range = (0.8, 1.3)
    accel_factor: Range = (0.8, 1.2)
    speed_dev_factor: Range = (0.6, 1.5)
    lc_speed_gain: Range = (0.5, 2.0)
    lc_cooperative: Range = (0.5, 1.0)
    lc_assertive: Range = (0.8, 1.6)


@dataclass(frozen=True)
class HighwayRanges:
    """Ranges of a highway site.

    Args:
        lanes: lanes per direction (choices).
        lane_width: lane width [m].
        speed_limit_kmh: speed limit [km/h]; the SUMO road speed, desired speeds scatter around it.
        truck_share: fraction of trucks.
        lane_flow: demand per lane and direction [veh/h]; each direction draws its own.
        bottleneck_probability: probability that the site has a lane drop downstream of the recorded
            section (fewer lanes on the lead-out edges of both roads).
        lanes_dropped: how many lanes such a drop removes (choices; at least one lane stays).
        on_ramp_probability: probability that a road (each direction on its own) has an on-ramp.
        off_ramp_probability: probability that a road has an off-ramp.
        acceleration_start: where an on-ramp's acceleration lane begins, after the road enters the
            recorded section [m].
        acceleration_length: acceleration lane length [m].
        deceleration_end: where an off-ramp's deceleration lane ends, before the road leaves the
            recorded section [m].
        deceleration_length: deceleration lane length [m].
        ramp_lane_flow: on-ramp demand [veh/h].
        exit_share: fraction of a road's demand that takes its off-ramp.
        ramp_speed_kmh: ramp road speed [km/h] (at most the speed limit).
        incident_probability: probability that a broken-down vehicle blocks a lane of the site (road
            and lane uniform).
        incident_position: where it stops, along the driving direction [m].
        incident_depart: when it enters the lead-in, after recording starts [s] (it reaches the
            recorded section about 15 s later).
        incident_duration: how long it blocks the lane [s].
        drivers: per-site driver heterogeneity.
        warmup: simulated seconds before recording (fixed; the 400 m lead-in fills in about 20 s).
    """

    lanes: tuple[int, ...] = (2, 3, 4)
    lane_width: Range = (3.25, 3.75)
    speed_limit_kmh: Range = (80.0, 130.0)
    truck_share: Range = (0.05, 0.30)
    lane_flow: Range = (450.0, 950.0)
    bottleneck_probability: float = 0.5
    lanes_dropped: tuple[int, ...] = (1, 2)
    on_ramp_probability: float = 0.5
    off_ramp_probability: float = 0.5
    acceleration_start: Range = (40.0, 120.0)
    acceleration_length: Range = (120.0, 250.0)
    deceleration_end: Range = (40.0, 120.0)
    deceleration_length: Range = (80.0, 200.0)
    ramp_lane_flow: Range = (200.0, 800.0)
    exit_share: Range = (0.05, 0.25)
    ramp_speed_kmh: Range = (60.0, 90.0)
    incident_probability: float = 0.25
    incident_position: Range = (100.0, 380.0)
    incident_depart: Range = (-30.0, 30.0)
    incident_duration: Range = (30.0, 120.0)
    drivers: DriverRanges = DriverRanges()
    warmup: float = 45.0


@dataclass(frozen=True)
class RoundaboutRanges:
    r"""Ranges of a single-lane roundabout site.

    Args:
        arms: number of arms (choices).
        diameter: outer ring diameter [m].
        ring_lane_width: ring lane width [m].
        min_gap_deg: smallest angle between neighbouring arms beyond the two arm spreads [deg]; the
            arm directions are otherwise uniform (irregular angles).
        entry_chord: distance between an arm's exit and entry points on the ring [m] (sets
            ``arm_spread`` for the ring radius).
        flare: radial distance within which entry/exit lanes curve onto the ring [m].
        entry_angle: angle of the entry/exit paths to the ring tangent [deg] (with ``flare``, the
            entry and exit radii).
        splitter_island: width of the island between entry and exit lanes [m].
        lane_width: arm lane width [m].
        ring_lat_accel: lateral acceleration on the ring's centre line [m/s^2]; sets the ring speed
            :math:`\sqrt{a r}` (SUMO does not slow down for the curvature of a lane) and the speeds of
            the entry/exit curves.
        arm_flow: entering demand per arm [veh/h], drawn per arm (asymmetric demand).
        turn_concentration: Dirichlet concentration of the exit choice per arms passed (small:
            uneven turning ratios); the U-turn gets a tenth of it.
        share_spread: log-normal spread of every class's share around its default (class mix).
        drivers: per-site driver heterogeneity.
        warmup: simulated seconds before recording (fixed; the 150 m arms fill in about 15 s).
    """

    arms: tuple[int, ...] = (3, 4, 5, 6)
    diameter: Range = (25.0, 60.0)
    ring_lane_width: Range = (4.0, 5.5)
    min_gap_deg: float = 12.0
    entry_chord: Range = (11.0, 16.0)
    flare: Range = (10.0, 20.0)
    entry_angle: Range = (60.0, 85.0)
    splitter_island: Range = (1.0, 4.0)
    lane_width: Range = (3.25, 4.0)
    ring_lat_accel: Range = (1.2, 2.0)
    arm_flow: Range = (120.0, 480.0)
    turn_concentration: float = 2.0
    share_spread: float = 0.5
    drivers: DriverRanges = DriverRanges()
    warmup: float = 40.0


@dataclass(frozen=True)
class SiteFamily:
    """A road type and its ranges (a row of :data:`SITE_FAMILIES`)."""

    kind: str
    ranges: HighwayRanges | RoundaboutRanges
    description: str


SITE_FAMILIES: Final[dict[str, SiteFamily]] = {
    "highway": SiteFamily("highway", HighwayRanges(), "training ranges"),
    "roundabout": SiteFamily("roundabout", RoundaboutRanges(), "training ranges"),
    "highway-out": SiteFamily(
        "highway",
        HighwayRanges(
            lanes=(5,), lane_width=(3.0, 3.2), speed_limit_kmh=(60.0, 75.0), truck_share=(0.3, 0.4)
        ),
        "out of range: 5 lanes, narrow lanes, 60-75 km/h, 30-40 % trucks",
    ),
    "roundabout-out": SiteFamily(
        "roundabout",
        RoundaboutRanges(arms=(7,), diameter=(65.0, 75.0)),
        "out of range: 7 arms, 65-75 m ring",
    ),
}


def site_rngs(seed: int, count: int) -> list[np.random.Generator]:
    """``count`` independent site generators from ``seed``.

    They are independent of the traffic seeds of :func:`mtpgo.data.synth.generate.recording_seeds`,
    which spawn from ``seed`` alone.
    """
    return [np.random.default_rng(s) for s in np.random.SeedSequence([seed, 1]).spawn(count)]


def _u(rng: np.random.Generator, r: Range, digits: int = 3) -> float:
    return round(float(rng.uniform(r[0], r[1])), digits)


def _drivers(
    types: tuple[VehicleType, ...], d: DriverRanges, rng: np.random.Generator
) -> tuple[VehicleType, ...]:
    tau, acc, dev = _u(rng, d.tau_factor), _u(rng, d.accel_factor), _u(rng, d.speed_dev_factor)
    lc = (
        ("lcSpeedGain", _u(rng, d.lc_speed_gain)),
        ("lcCooperative", _u(rng, d.lc_cooperative)),
        ("lcAssertive", _u(rng, d.lc_assertive)),
    )
    return tuple(
        dataclasses.replace(
            t,
            tau=round(t.tau * tau, 3),
            accel=round(t.accel * acc, 3),
            decel=round(t.decel * acc, 3),
            speed_factor_dev=round(t.speed_factor_dev * dev, 4),
            lc_params=lc,
        )
        for t in types
    )


def _highway(r: HighwayRanges, rng: np.random.Generator, location_id: int) -> HighwayScenario:
    lanes = int(rng.choice(r.lanes))
    limit = _u(rng, r.speed_limit_kmh, 1) / 3.6
    trucks = _u(rng, r.truck_share)
    types = tuple(
        dataclasses.replace(t, share=trucks if t.vclass == "truck" else 1.0 - trucks) for t in HIGHWAY_TYPES
    )
    flow = (round(lanes * _u(rng, r.lane_flow, 1), 1), round(lanes * _u(rng, r.lane_flow, 1), 1))
    bottleneck = bool(rng.random() < r.bottleneck_probability)
    dropped = int(rng.choice(r.lanes_dropped))
    width = _u(rng, r.lane_width)
    drivers = _drivers(types, r.drivers, rng)
    # the ramps and the incident are drawn last, so that the other values are those of a site without
    # them; their values are drawn whether used or not, so the same number of draws every time
    scn = HighwayScenario(
        lanes=lanes,
        lane_width=width,
        road_speed=round(limit, 4),
        speed_limit=round(limit, 4),
        flow=flow,
        lead_out_lanes=max(1, lanes - dropped) if bottleneck else None,
        vehicle_types=drivers,
        location_id=location_id,
        warmup=r.warmup,
    )
    on: list[OnRamp | None] = []
    off: list[OffRamp | None] = []
    for _ in range(2):  # upper road, lower road
        has_on, has_off = (
            bool(rng.random() < r.on_ramp_probability),
            bool(rng.random() < r.off_ramp_probability),
        )
        on_ramp = OnRamp(
            _u(rng, r.acceleration_start, 1), _u(rng, r.acceleration_length, 1), _u(rng, r.ramp_lane_flow, 1)
        )
        end = round(scn.length - _u(rng, r.deceleration_end, 1), 1)
        off_ramp = OffRamp(end, _u(rng, r.deceleration_length, 1), _u(rng, r.exit_share))
        on.append(on_ramp if has_on else None)
        off.append(off_ramp if has_off else None)
    ramp_speed = min(_u(rng, r.ramp_speed_kmh, 1) / 3.6, limit)
    has_incident = bool(rng.random() < r.incident_probability)
    incident = Incident(
        road=int(rng.integers(0, 2)),
        lane=int(rng.integers(0, lanes)),
        position=_u(rng, r.incident_position, 1),
        depart=_u(rng, r.incident_depart, 1),
        duration=_u(rng, r.incident_duration, 1),
    )
    return dataclasses.replace(
        scn,
        on_ramps=(on[0], on[1]),
        off_ramps=(off[0], off[1]),
        ramp_speed=round(ramp_speed, 4),
        incident=incident if has_incident else None,
    )


def _arm_angles(n: int, spread: float, min_gap: float, rng: np.random.Generator) -> tuple[float, ...]:
    """``n`` irregular arm directions at least ``2 spread + min_gap`` apart (sorted, degrees)."""
    need = 2.0 * spread + min_gap
    slack = 360.0 - n * need
    # the gaps are the minimum plus a Dirichlet share of the slack: uniform over the feasible set
    gaps = need + slack * rng.dirichlet(np.ones(n))
    start = float(rng.uniform(0.0, 360.0))
    offsets = np.concatenate([[0.0], np.cumsum(gaps[:-1])])
    return tuple(sorted(round((start + float(g)) % 360.0, 2) for g in offsets))


def _roundabout(r: RoundaboutRanges, rng: np.random.Generator, location_id: int) -> RoundaboutScenario:
    n = int(rng.choice(r.arms))
    ring_lane = _u(rng, r.ring_lane_width)
    chord = _u(rng, r.entry_chord)
    # the smallest ring that fits n arms with this chord: 2 n spread + n min_gap <= 360
    for _ in range(100):
        diameter = _u(rng, r.diameter, 2)
        radius = diameter / 2.0 - ring_lane / 2.0
        spread = math.degrees(math.asin(min(1.0, chord / (2.0 * radius))))
        if n * (2.0 * spread + r.min_gap_deg) < 360.0 and chord < 2.0 * radius:
            break
    else:
        raise ValueError(f"no ring in {r.diameter} m fits {n} arms with {chord} m between exit and entry")
    angles = _arm_angles(n, spread, r.min_gap_deg, rng)
    lat_accel = _u(rng, r.ring_lat_accel)
    weights = np.r_[np.full(n - 1, r.turn_concentration), 0.1 * r.turn_concentration]
    turns = tuple(round(float(p), 4) for p in rng.dirichlet(weights))
    shares = np.array([t.share for t in ROUNDABOUT_TYPES]) * rng.lognormal(
        0.0, r.share_spread, len(ROUNDABOUT_TYPES)
    )
    shares /= shares.sum()
    types = tuple(
        dataclasses.replace(t, share=round(float(s), 4))
        for t, s in zip(ROUNDABOUT_TYPES, shares, strict=True)
    )
    return RoundaboutScenario(
        diameter=diameter,
        ring_lane_width=ring_lane,
        arm_angles=angles,
        lane_width=_u(rng, r.lane_width),
        splitter_island=_u(rng, r.splitter_island),
        flare=_u(rng, r.flare),
        arm_spread=round(spread, 3),
        entry_angle=_u(rng, r.entry_angle),
        ring_speed=round(math.sqrt(lat_accel * radius), 4),
        curve_lat_accel=lat_accel,
        arm_flow=tuple(_u(rng, r.arm_flow, 1) for _ in range(n)),
        turn_probs=turns,
        vehicle_types=_drivers(types, r.drivers, rng),
        location_id=location_id,
        warmup=r.warmup,
    )


def draw_site(family: str, rng: np.random.Generator, location_id: int) -> Scenario:
    """One site of ``family`` (a key of :data:`SITE_FAMILIES`) with ``locationId`` ``location_id``.

    Raises:
        ValueError: unknown family (the message lists the valid ones), or ranges that cannot be met.
    """
    if family not in SITE_FAMILIES:
        raise ValueError(f"unknown site family {family!r}; valid: {', '.join(SITE_FAMILIES)}")
    ranges = SITE_FAMILIES[family].ranges
    if isinstance(ranges, HighwayRanges):
        return _highway(ranges, rng, location_id)
    return _roundabout(ranges, rng, location_id)
