"""SUMO road networks for the scenarios: plain XML nodes and edges, compiled by ``netconvert``.

World frame: metres, x east, y north (SUMO's own frame; ``netconvert`` is told not to shift it).
Highway: the recorded section is ``0 <= x <= length``; the lower road (driving direction 2, moving +x)
lies below ``y = -median / 2``, the upper road (direction 1, moving -x) above ``y = +median / 2``.
Roundabout: centred on the origin; the ring runs counter-clockwise.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
from importlib import metadata
from pathlib import Path

import numpy as np
import sumo

from mtpgo.data.synth.ramps import ROADS, road_plan
from mtpgo.data.synth.scenarios import HighwayScenario, RoundaboutScenario, Scenario

__all__ = [
    "build_network",
    "highway_plain_xml",
    "highway_recorded_edges",
    "roundabout_plain_xml",
    "sumo_binary",
    "sumo_version",
]

# polyline resolution of the ring arcs [deg] and points per entry/exit curve: fine enough that SUMO's
# piecewise-linear lane geometry does not show up as acceleration spikes
_RING_STEP_DEG: float = 1.0
_CURVE_POINTS: int = 48
# half length [m] of the junction between an arm's curve and its straight, and the square's corners
_JOINT_HALF_LENGTH: float = 0.75
_SQUARE: tuple[tuple[float, float], ...] = ((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0))


def sumo_version() -> str:
    """Version of the installed ``eclipse-sumo`` wheel: its simulations differ between releases."""
    return metadata.version("eclipse-sumo")


def sumo_binary(name: str) -> str:
    """Path of the SUMO tool ``name`` (``sumo``, ``netconvert``) shipped in the ``eclipse-sumo`` wheel."""
    path = os.path.join(sumo.SUMO_HOME, "bin", name)
    if not os.path.exists(path):
        raise FileNotFoundError(f"SUMO binary {name!r} not found at {path}; is eclipse-sumo installed?")
    return path


def _xml_nodes(nodes: list[tuple[str, float, float]], shapes: dict[str, np.ndarray] | None = None) -> str:
    rows = []
    for nid, x, y in nodes:
        shape = (shapes or {}).get(nid)
        attr = "" if shape is None else ' shape="' + " ".join(f"{a:.4f},{b:.4f}" for a, b in shape) + '"'
        rows.append(f'  <node id="{nid}" x="{x:.4f}" y="{y:.4f}"{attr}/>\n')
    return "<nodes>\n" + "".join(rows) + "</nodes>\n"


def highway_plain_xml(scn: HighwayScenario) -> tuple[str, str, str]:
    """Plain-XML ``(nodes, edges, connections)`` of the two-road highway of ``scn``.

    Each road is a lead-in, the recorded section and a lead-out, with ``scn.lanes`` lanes drawn to the
    right of the edge line (``spreadType="right"``), so the inner lane marking lies exactly at
    ``y = -+median / 2``; the recorded section is cut where auxiliary lanes begin and end, and the
    ramps join there (:func:`mtpgo.data.synth.ramps.road_plan`).
    """
    plans = [road_plan(scn, road) for road in reversed(range(len(ROADS)))]  # lower road first
    nodes = [n for plan in plans for n in plan.nodes]
    edges = ["<edges>", *(e for plan in plans for e in plan.edges), "</edges>\n"]
    connections = ["<connections>", *(c for plan in plans for c in plan.connections), "</connections>\n"]
    return _xml_nodes(nodes), "\n".join(edges), "\n".join(connections)


def highway_recorded_edges(scn: HighwayScenario, net_xml: str) -> list[str]:
    """The edges whose vehicles can be inside the recorded section (the FCD is filtered to them).

    ``net_xml`` is the compiled network: the internal lanes of the junctions between recorded edges
    (where auxiliary lanes begin and end, ramps join and leave) are recorded too, so that no vehicle
    drops out of the FCD while it crosses one.
    """
    plans = [road_plan(scn, road) for road in reversed(range(len(ROADS)))]
    nodes = {n for plan in plans for n in plan.junctions}
    internal = [
        eid
        for eid in re.findall(r'<edge id="(:[^"]+)" function="internal"', net_xml)
        if eid[1:].rsplit("_", 1)[0] in nodes
    ]
    return [e for plan in plans for e in plan.recorded] + internal


def _bezier(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, p3: np.ndarray, n: int) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)[:, None]
    curve: np.ndarray = (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3
    return curve


def _unit(deg: float) -> np.ndarray:
    return np.array([math.cos(math.radians(deg)), math.sin(math.radians(deg))])


def _min_radius(points: np.ndarray) -> float:
    """Smallest circumradius of three consecutive points of a polyline [m]."""
    a, b, c = points[:-2], points[1:-1], points[2:]
    ab, bc, ca = (np.linalg.norm(q - p, axis=1) for p, q in ((a, b), (b, c), (c, a)))
    cross = np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
    with np.errstate(divide="ignore"):
        radius = np.where(cross > 1e-12, ab * bc * ca / (2.0 * cross), np.inf)
    return float(radius.min())


def _edge(eid: str, src: str, dst: str, width: float, speed: float, shape: np.ndarray | None) -> str:
    geometry = "" if shape is None else ' shape="' + " ".join(f"{x:.4f},{y:.4f}" for x, y in shape) + '"'
    return (
        f'  <edge id="{eid}" from="{src}" to="{dst}" numLanes="1" speed="{speed:.4f}"'
        f' width="{width:.4f}" spreadType="center"{geometry}/>'
    )


def roundabout_plain_xml(scn: RoundaboutScenario) -> tuple[str, str]:
    r"""Plain-XML ``(nodes, edges)`` of the roundabout of ``scn``.

    Arm ``i`` at angle :math:`a_i` leaves the ring at node ``x{i}`` (angle :math:`a_i - \delta`, with
    :math:`\delta` = ``arm_spread``) by the exit curve ``outc{i}`` then the straight ``out{i}``, and
    joins it at node ``e{i}`` (:math:`a_i + \delta`) by the straight ``in{i}`` then the curve
    ``inc{i}``. Entry and exit lanes run parallel to the arm axis, ``splitter_island / 2 +
    lane_width / 2`` either side of it (driving on the right), and curve onto the ring within ``flare``
    metres of it: cubic Bezier curves meeting the ring at ``entry_angle`` to its tangent, with speed
    :math:`\sqrt{a_{lat} r_{min}}` (``curve_lat_accel``, capped by ``arm_speed``). Ring edges
    ``ring{k}`` are the counter-clockwise arcs between consecutive ring nodes.
    """
    angles = sorted(a % 360.0 for a in scn.arm_angles)
    gaps = np.diff([*angles, angles[0] + 360.0])
    if len(angles) < 2 or gaps.min() <= 2.0 * scn.arm_spread:
        raise ValueError(
            f"arm_angles {scn.arm_angles!r}: need >= 2 arms, more than 2 * arm_spread"
            f" = {2 * scn.arm_spread} deg apart"
        )
    r = scn.ring_radius
    off = scn.splitter_island / 2.0 + scn.lane_width / 2.0
    nodes: list[tuple[str, float, float]] = []
    shapes: dict[str, np.ndarray] = {}
    ring_nodes: list[tuple[float, str]] = []
    edges = ["<edges>"]
    for i, a in enumerate(angles):
        u = _unit(a)
        n = np.array([-u[1], u[0]])  # ring direction at the arm (counter-clockwise)
        for kind, sign in (("x", -1.0), ("e", 1.0)):
            b = a + sign * scn.arm_spread
            p_ring = r * _unit(b)
            # tangent of the path where it meets the ring, along the travel direction
            t_ring = _unit(b + 90.0 + sign * scn.entry_angle)
            p_arm = (r + scn.flare) * u + sign * off * n
            p_far = (r + scn.arm_length) * u + sign * off * n
            k = 0.45 * float(np.linalg.norm(p_arm - p_ring))
            nodes += [
                (f"{kind}{n_}{i}", float(p[0]), float(p[1]))
                for n_, p in (("", p_ring), ("a", p_arm), ("f", p_far))
            ]
            # an explicit junction square where curve and straight meet: without it netconvert makes a
            # 0.1 m internal lane of zero geometric length, and vehicles visibly stall on it
            h, w = _JOINT_HALF_LENGTH, scn.lane_width / 2.0
            shapes[f"{kind}a{i}"] = np.array([p_arm + su * h * u + sn * w * n for su, sn in _SQUARE])
            ring_nodes.append((b % 360.0, f"{kind}{i}"))
            if kind == "x":  # ring -> arm: curve, then straight
                curve = _bezier(p_ring, p_ring + k * t_ring, p_arm - k * u, p_arm, _CURVE_POINTS)
                v = min(scn.arm_speed, math.sqrt(scn.curve_lat_accel * _min_radius(curve)))
                edges.append(_edge(f"outc{i}", f"x{i}", f"xa{i}", scn.lane_width, v, curve))
                edges.append(_edge(f"out{i}", f"xa{i}", f"xf{i}", scn.lane_width, scn.arm_speed, None))
            else:  # arm -> ring: straight, then curve
                curve = _bezier(p_arm, p_arm - k * u, p_ring - k * t_ring, p_ring, _CURVE_POINTS)
                v = min(scn.arm_speed, math.sqrt(scn.curve_lat_accel * _min_radius(curve)))
                edges.append(_edge(f"in{i}", f"ef{i}", f"ea{i}", scn.lane_width, scn.arm_speed, None))
                edges.append(_edge(f"inc{i}", f"ea{i}", f"e{i}", scn.lane_width, v, curve))
    ring_nodes.sort()
    for k, (a0, n0) in enumerate(ring_nodes):
        a1, n1 = ring_nodes[(k + 1) % len(ring_nodes)]
        a1 += 360.0 if a1 <= a0 else 0.0
        ts = np.radians(np.linspace(a0, a1, max(2, math.ceil((a1 - a0) / _RING_STEP_DEG)) + 1))
        arc = np.c_[r * np.cos(ts), r * np.sin(ts)]
        edges.append(_edge(f"ring{k}", n0, n1, scn.ring_lane_width, scn.ring_speed, arc))
    ids = " ".join(n for _, n in ring_nodes)
    ring_edges = " ".join(f"ring{k}" for k in range(len(ring_nodes)))
    edges.append(f'  <roundabout nodes="{ids}" edges="{ring_edges}"/>')
    edges.append("</edges>\n")
    return _xml_nodes(nodes, shapes), "\n".join(edges)


def build_network(scn: Scenario, workdir: Path) -> Path:
    """Write the plain XML of ``scn`` into ``workdir`` and compile it with ``netconvert``.

    Returns:
        Path of the compiled ``net.net.xml``.

    Raises:
        RuntimeError: ``netconvert`` failed (its output is in the message).
    """
    if isinstance(scn, HighwayScenario):
        nodes, edges, connections = highway_plain_xml(scn)
    else:
        (nodes, edges), connections = roundabout_plain_xml(scn), "<connections>\n</connections>\n"
    workdir.mkdir(parents=True, exist_ok=True)
    for suffix, text in (("nod", nodes), ("edg", edges), ("con", connections)):
        (workdir / f"net.{suffix}.xml").write_text(text)
    net = workdir / "net.net.xml"
    cmd = [
        sumo_binary("netconvert"),
        "--node-files", str(workdir / "net.nod.xml"),
        "--edge-files", str(workdir / "net.edg.xml"),
        "--connection-files", str(workdir / "net.con.xml"),
        "--output-file", str(net),
        "--offset.disable-normalization", "true",
        "--precision", "4",
        "--no-turnarounds", "true",
        "--junctions.corner-detail", "8",
        "--junctions.internal-link-detail", "20",
        "--no-warnings", "true",
    ]  # fmt: skip
    if isinstance(scn, RoundaboutScenario):
        # SUMO slows vehicles on junction turns to this mean lateral acceleration [m/s^2]
        cmd += ["--junctions.limit-turn-speed", f"{scn.curve_lat_accel}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"netconvert failed ({proc.returncode}): {proc.stderr.strip()}")
    return net
