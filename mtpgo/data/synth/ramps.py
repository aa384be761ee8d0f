"""On- and off-ramps of the highway: the auxiliary lanes in the recorded section and the ramp roads.

Per road, :func:`road_plan` turns a scenario's ramps into SUMO plain XML (nodes, edges, explicit lane
connections) and the routes over them. Coordinates: ``s`` runs along the road's driving direction from
where it enters the recorded section (world ``x = s`` on the lower road, ``length - s`` on the upper
one); ``d`` is the distance to the right of the road's inner edge line, towards the verge.

An acceleration lane is one more lane on the right of the road from the ramp's join to its end, where it
stops (no lane connection: its vehicles must have merged left by then). A deceleration lane begins
beside the slow lane (no lane leads into it: exiting vehicles change lanes, a fork would move them
sideways by a lane width within the junction) and leads only to the off-ramp. An acceleration lane
that ends fewer than ``weave_gap`` metres before a deceleration lane begins becomes one lane with it,
from the on-ramp to the off-ramp (a weaving section). Ramps are S-curves from ``ramp_offset`` metres
beside their lane, ``ramp_curve`` metres long, with ``ramp_lead`` metres of straight ramp road beyond.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mtpgo.data.synth.scenarios import HighwayScenario

__all__ = ["ROADS", "AuxLane", "RoadPlan", "aux_lanes", "road_plan", "stop_edge"]

# the roads in the order of ``flow``, ``on_ramps`` and ``off_ramps``
ROADS: tuple[str, str] = ("upper", "lower")
# extra length of the recorded edges beyond the image, so that a vehicle whose centre is in the image
# always has its front (SUMO's reference point) on a recorded edge: > half the longest vehicle
EDGE_MARGIN: float = 15.0
_CURVE_POINTS: int = 24
# smallest distance of a stop from the ends of its edge [m]
_STOP_CLEARANCE: float = 10.0


@dataclass(frozen=True)
class AuxLane:
    """An auxiliary lane of one road.

    From ``start`` to ``end`` (``s``, metres), fed by an on-ramp and/or leading to an off-ramp.
    """

    start: float
    end: float
    on_ramp: bool
    off_ramp: bool


@dataclass
class RoadPlan:
    """One road in SUMO plain XML and its routes.

    Attributes:
        nodes: ``(id, x, y)`` in the world frame.
        edges: ``<edge>`` elements.
        connections: ``<connection>`` elements (the lanes at the ends of the auxiliary lanes).
        recorded: edges whose vehicles can be inside the recorded section.
        junctions: nodes between recorded edges (their internal lanes are recorded too).
        routes: route id -> edge ids: ``{road}`` (through), ``{road}_exit`` (to the off-ramp),
            ``{road}_ramp`` (from the on-ramp), the last two where the road has such a ramp.
    """

    nodes: list[tuple[str, float, float]] = field(default_factory=list)
    edges: list[str] = field(default_factory=list)
    connections: list[str] = field(default_factory=list)
    recorded: list[str] = field(default_factory=list)
    junctions: list[str] = field(default_factory=list)
    routes: dict[str, list[str]] = field(default_factory=dict)


def aux_lanes(scn: HighwayScenario, road: int) -> tuple[AuxLane, ...]:
    """The auxiliary lanes of road ``road`` (0 upper, 1 lower), ordered along ``s``.

    Raises:
        ValueError: a ramp lane outside the recorded section, of non-positive length, or an off-ramp
            that does not leave at least ``weave_gap`` metres downstream of the on-ramp's join.
    """
    on, off = scn.on_ramps[road], scn.off_ramps[road]
    spans = []
    if on is not None:  # rounded: the spans are written to synth.json
        spans.append(("on_ramps", on.start, round(on.start + on.length, 4)))
    if off is not None:
        spans.append(("off_ramps", round(off.end - off.length, 4), off.end))
    for name, a, b in spans:
        if not 0.0 < a < b < scn.length:
            raise ValueError(
                f"{name}[{road}]: its lane runs from {a:g} to {b:g} m; it must lie inside the recorded"
                f" section (0, {scn.length:g}) with a positive length"
            )
    if on is None or off is None:
        return tuple(AuxLane(a, b, name == "on_ramps", name == "off_ramps") for name, a, b in spans)
    (_, a0, a1), (_, d0, d1) = spans
    if d1 < a0 + scn.weave_gap:
        raise ValueError(
            f"road {road}: the off-ramp leaves at {d1:g} m, less than weave_gap = {scn.weave_gap:g} m"
            f" downstream of where the on-ramp joins ({a0:g} m)"
        )
    if a1 + scn.weave_gap > d0:
        return (AuxLane(a0, d1, True, True),)
    return (AuxLane(a0, a1, True, False), AuxLane(d0, d1, False, True))


def _bezier(p0: np.ndarray, p3: np.ndarray) -> np.ndarray:
    """S-curve from ``p0`` to ``p3`` (``(s, d)`` points) with tangents along ``s`` at both ends."""
    h = 0.5 * (p3[0] - p0[0])
    p1, p2 = p0 + np.array([h, 0.0]), p3 - np.array([h, 0.0])
    t = np.linspace(0.0, 1.0, _CURVE_POINTS)[:, None]
    curve: np.ndarray = (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3
    return curve


def road_plan(scn: HighwayScenario, road: int) -> RoadPlan:
    """Nodes, edges, connections and routes of road ``road`` (0 upper, 1 lower) of ``scn``."""
    name = ROADS[road]
    p = name[0]
    aux = aux_lanes(scn, road)
    out_lanes = scn.lanes if scn.lead_out_lanes is None else scn.lead_out_lanes
    if not 1 <= out_lanes <= scn.lanes:
        raise ValueError(f"lead_out_lanes must lie in 1..lanes ({scn.lanes}), got {scn.lead_out_lanes}")

    def world(s: float, d: float) -> tuple[float, float]:
        if name == "lower":
            return s, -scn.median / 2.0 - d
        return scn.length - s, scn.median / 2.0 + d

    def edge(eid: str, src: str, dst: str, lanes: int, speed: float, shape: np.ndarray | None = None) -> str:
        # the road's edge line is its inner border; a ramp's nodes and shape lie on its centre line
        spread = "right" if eid in names else "center"
        geometry = ""
        if shape is not None:
            geometry = ' shape="' + " ".join("{:.4f},{:.4f}".format(*world(s, d)) for s, d in shape) + '"'
        return (
            f'  <edge id="{eid}" from="{src}" to="{dst}" numLanes="{lanes}" speed="{speed:.4f}"'
            f' width="{scn.lane_width:.4f}" spreadType="{spread}"{geometry}/>'
        )

    def connect(src: str, dst: str, pairs: list[tuple[int, int]]) -> None:
        plan.connections += [
            f'  <connection from="{src}" to="{dst}" fromLane="{a}" toLane="{b}"/>' for a, b in pairs
        ]

    # main road: lead-in, recorded segments (auxiliary ones with one lane more), lead-out
    m = EDGE_MARGIN
    cuts = [-scn.lead_in, -m, *(s for a in aux for s in (a.start, a.end)), scn.length + m]
    cuts.append(scn.length + scn.lead_out)
    names, lanes = [f"{name}_in"], [scn.lanes]
    for k in range(len(cuts) - 3):
        is_aux = k % 2 == 1
        names.append(f"{name}_aux{k // 2}" if is_aux else f"{name}_rec{k // 2}" if aux else f"{name}_rec")
        lanes.append(scn.lanes + 1 if is_aux else scn.lanes)
    names.append(f"{name}_out")
    lanes.append(out_lanes)
    plan = RoadPlan(nodes=[(f"{p}{i}", *world(s, 0.0)) for i, s in enumerate(cuts)])
    for i, (eid, n) in enumerate(zip(names, lanes, strict=True)):
        plan.edges.append(edge(eid, f"{p}{i}", f"{p}{i + 1}", n, scn.road_speed))
    plan.recorded = names[1:-1]
    plan.junctions = [f"{p}{i}" for i in range(2, len(names) - 1)]
    through = list(names)
    plan.routes[name] = through
    n, d_aux = scn.lanes, scn.lanes * scn.lane_width + scn.lane_width / 2.0
    for k, a in enumerate(aux):
        i = 2 + 2 * k  # the aux edge's index in names (and its start node's)
        before, lane, after = names[i - 1], names[i], names[i + 1]
        shifted = [(j, j + 1) for j in range(n)]
        if a.on_ramp:  # the ramp feeds the new lane 0, the road's lanes move one to the left
            ramp, lead = f"{name}_on", f"{name}_onin"
            s1 = a.start - scn.ramp_curve
            plan.nodes += [
                (f"{p}on0", *world(s1 - scn.ramp_lead, d_aux + scn.ramp_offset)),
                (f"{p}on1", *world(s1, d_aux + scn.ramp_offset)),
            ]
            curve = _bezier(np.array([s1, d_aux + scn.ramp_offset]), np.array([a.start, d_aux]))
            plan.edges.append(edge(lead, f"{p}on0", f"{p}on1", 1, scn.ramp_speed))
            plan.edges.append(edge(ramp, f"{p}on1", f"{p}{i}", 1, scn.ramp_speed, curve))
            connect(ramp, lane, [(0, 0)])
            connect(before, lane, shifted)
            plan.recorded += [lead, ramp]
            plan.junctions.append(f"{p}on1")
            plan.routes[f"{name}_ramp"] = [lead, ramp, *through[i:]]
        else:  # a deceleration lane opens beside the slow lane: exiting vehicles change into it
            connect(before, lane, shifted)
        if a.off_ramp:  # lane 0 leads only to the ramp
            ramp, lead = f"{name}_off", f"{name}_offout"
            s1 = a.end + scn.ramp_curve
            plan.nodes += [
                (f"{p}off0", *world(s1, d_aux + scn.ramp_offset)),
                (f"{p}off1", *world(s1 + scn.ramp_lead, d_aux + scn.ramp_offset)),
            ]
            curve = _bezier(np.array([a.end, d_aux]), np.array([s1, d_aux + scn.ramp_offset]))
            plan.edges.append(edge(ramp, f"{p}{i + 1}", f"{p}off0", 1, scn.ramp_speed, curve))
            plan.edges.append(edge(lead, f"{p}off0", f"{p}off1", 1, scn.ramp_speed))
            connect(lane, ramp, [(0, 0)])
            plan.recorded += [ramp, lead]
            plan.junctions.append(f"{p}off0")
            plan.routes[f"{name}_exit"] = [*through[: i + 1], ramp, lead]
        # an acceleration lane's lane 0 ends: no connection, its vehicles must merge before
        connect(lane, after, [(j + 1, j) for j in range(n)])
    return plan


def stop_edge(scn: HighwayScenario, road: int, position: float) -> tuple[str, float, int]:
    """The recorded edge of road ``road`` at ``position`` (``s``).

    Returns ``(edge id, position on it, lanes added on its right)``; the last is 1 on an auxiliary
    lane's edge, whose main lanes shift by one.

    Raises:
        ValueError: ``position`` is not inside the recorded section.
    """
    if not 0.0 < position < scn.length:
        raise ValueError(f"position {position:g} m is not inside the recorded section (0, {scn.length:g})")
    aux = aux_lanes(scn, road)
    if not aux:
        return f"{ROADS[road]}_rec", position + EDGE_MARGIN, 0
    cuts = [-EDGE_MARGIN, *(s for a in aux for s in (a.start, a.end)), scn.length + EDGE_MARGIN]
    k = int(np.searchsorted(cuts, position, side="right")) - 1
    kind = f"aux{k // 2}" if k % 2 == 1 else f"rec{k // 2}"
    # netconvert shortens an edge by its junctions' internal lanes (a few metres): keep clear of its ends
    offset = min(max(position - cuts[k], _STOP_CLEARANCE), cuts[k + 1] - cuts[k] - _STOP_CLEARANCE)
    return f"{ROADS[road]}_{kind}", offset, k % 2
