"""SUMO demand for the scenarios: vehicle types (with drawn dimensions) and Poisson flows.

Arrivals of every flow are a Poisson process (``period="exp(rate)"``) so headways are exponential;
the class of each vehicle is drawn from a ``vTypeDistribution`` whose members are the class variants
of :class:`~mtpgo.data.synth.scenarios.VehicleType` with sizes drawn per recording.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mtpgo.data.synth.ramps import ROADS, road_plan, stop_edge
from mtpgo.data.synth.scenarios import HighwayScenario, Incident, RoundaboutScenario, Scenario, VehicleType

__all__ = ["DrawnType", "draw_types", "routes_xml"]

# car-following and lane-change models of every vType: IDM is smooth (no per-step random dawdling,
# which at a 0.04 s step turns into acceleration noise); SL2015 is the sublane model, whose lateral
# speed/acceleration limits give continuous lane changes
CAR_FOLLOW_MODEL = "IDM"
LANE_CHANGE_MODEL = "SL2015"


@dataclass(frozen=True)
class DrawnType:
    """One SUMO vType of a recording: a class variant with its drawn size."""

    sumo_id: str
    cls: VehicleType
    length: float
    width: float
    probability: float


def draw_types(types: tuple[VehicleType, ...], rng: np.random.Generator) -> list[DrawnType]:
    """Draw ``variants`` sizes per class, uniformly in its length and width ranges.

    Returns:
        One :class:`DrawnType` per variant; probabilities sum to 1 (class shares are normalised).

    Raises:
        ValueError: shares are not positive.
    """
    total = sum(t.share for t in types)
    if total <= 0 or any(t.share < 0 for t in types):
        raise ValueError(
            f"vehicle type shares must be >= 0 with a positive sum, got {[t.share for t in types]}"
        )
    drawn = []
    for t in types:
        for k in range(t.variants):
            length = float(np.round(rng.uniform(*t.length), 2))
            width = float(np.round(rng.uniform(*t.width), 2))
            drawn.append(DrawnType(f"{t.name}_{k}", t, length, width, t.share / total / t.variants))
    return drawn


def _vtype_xml(d: DrawnType) -> str:
    t = d.cls
    lo, hi = t.speed_factor_range
    return (
        f'  <vType id="{d.sumo_id}" vClass="{t.vclass}" length="{d.length:.2f}" width="{d.width:.2f}"'
        f' accel="{t.accel}" decel="{t.decel}" emergencyDecel="{t.emergency_decel}"'
        f' maxSpeed="{t.max_speed}" speedFactor="normc({t.speed_factor_mean},{t.speed_factor_dev},{lo},{hi})"'
        f' minGap="{t.min_gap}" tau="{t.tau}" carFollowModel="{CAR_FOLLOW_MODEL}"'
        f' laneChangeModel="{LANE_CHANGE_MODEL}" maxSpeedLat="{t.max_speed_lat}"'
        f' lcAccelLat="{t.lc_accel_lat}" latAlignment="{t.lat_alignment}"'
        + "".join(f' {name}="{value}"' for name, value in t.lc_params)
        + "/>"
    )


def _flow_xml(fid: str, edges: str, rate_per_h: float, end: float, lane: str) -> str:
    if rate_per_h <= 0:
        return ""
    return (
        f'  <flow id="{fid}" type="mix" begin="0" end="{end:.2f}" period="exp({rate_per_h / 3600.0:.6f})"'
        f' {edges} departLane="{lane}" departSpeed="desired"/>'
    )


def routes_xml(scn: Scenario, types: list[DrawnType], end: float) -> str:
    """The SUMO route file of ``scn``: vTypes, their distribution ``mix`` and the flows until ``end`` s.

    Highway: per road a through flow over lead-in, recorded and lead-out edges (random departure
    lane), an exiting flow to its off-ramp (the off-ramp's share of the road's demand, departing on the
    slow lane: from a random lane, dense traffic leaves them too little room to reach the deceleration
    lane, and they crawl sideways in a queue) and a flow from its on-ramp through to the lead-out; a
    scenario's incident is one more vehicle (a car) with a stop.
    Roundabout: one flow per (entry arm, exit arm) pair; SUMO routes it around the ring.
    """
    rows = ["<routes>"]
    rows += [_vtype_xml(d) for d in types]
    ids = " ".join(d.sumo_id for d in types)
    probs = " ".join(f"{d.probability:.6f}" for d in types)
    rows.append(f'  <vTypeDistribution id="mix" vTypes="{ids}" probabilities="{probs}"/>')
    if isinstance(scn, HighwayScenario):
        rows += _highway_flows(scn, end, next(d.sumo_id for d in types if d.cls.vclass == "passenger"))
    else:
        rows += _roundabout_flows(scn, end)
    rows.append("</routes>\n")
    return "\n".join(r for r in rows if r)


def _highway_flows(scn: HighwayScenario, end: float, car: str) -> list[str]:
    rows = []
    for road, name in enumerate(ROADS):
        routes = road_plan(scn, road).routes
        on, off = scn.on_ramps[road], scn.off_ramps[road]
        share = 0.0 if off is None else off.share
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"off_ramps[{road}].share must lie in [0, 1], got {share}")
        flows = [(name, scn.flow[road] * (1.0 - share), "random")]
        if off is not None:
            flows.append((f"{name}_exit", scn.flow[road] * share, "0"))  # exiting drivers keep right
        if on is not None:
            flows.append((f"{name}_ramp", on.flow, "0"))
        for route, rate, lane in flows:
            rows.append(f'  <route id="{route}" edges="{" ".join(routes[route])}"/>')
            rows.append(_flow_xml(route, f'route="{route}"', rate, end, lane))
    if scn.incident is not None:
        rows.append(_incident_xml(scn, scn.incident, car))
    return rows


def _incident_xml(scn: HighwayScenario, inc: Incident, vtype: str) -> str:
    """The broken-down vehicle: the road's through route, a stop on its lane for ``duration`` s."""
    if inc.road not in (0, 1) or not 0 <= inc.lane < scn.lanes or inc.duration <= 0:
        raise ValueError(
            f"incident: road must be 0 or 1, lane in 0..{scn.lanes - 1} and duration > 0, got {inc!r}"
        )
    edge, offset, extra = stop_edge(scn, inc.road, inc.position)
    depart = scn.warmup + inc.depart
    if depart < 0:
        raise ValueError(f"incident: depart = {inc.depart} s lies before the warm-up ({scn.warmup} s) starts")
    return (
        f'  <vehicle id="incident" type="{vtype}" depart="{depart:.2f}" route="{ROADS[inc.road]}"'
        f' departLane="best" departSpeed="desired">\n'
        f'    <stop lane="{edge}_{inc.lane + extra}" endPos="{offset:.2f}" duration="{inc.duration:.2f}"/>\n'
        "  </vehicle>"
    )


def _roundabout_flows(scn: RoundaboutScenario, end: float) -> list[str]:
    n = len(scn.arm_angles)
    if len(scn.arm_flow) != n:
        raise ValueError(f"arm_flow needs one value per arm ({n}), got {scn.arm_flow!r}")
    if len(scn.turn_probs) != n:
        raise ValueError(f"turn_probs needs one value per exit choice ({n}), got {scn.turn_probs!r}")
    p = np.asarray(scn.turn_probs, dtype=float)
    if (p < 0).any() or p.sum() <= 0:
        raise ValueError(f"turn_probs must be >= 0 with a positive sum, got {scn.turn_probs!r}")
    p = p / p.sum()
    rows = []
    for i in range(n):
        for k in range(1, n + 1):
            j = (i + k) % n
            edges = f'from="in{i}" to="out{j}"'
            rows.append(_flow_xml(f"f{i}_{j}", edges, scn.arm_flow[i] * p[k - 1], end, "best"))
    return rows
