"""Known-answer tests of the generator's pieces (no SUMO run, except netconvert on the registry)."""

from __future__ import annotations

import dataclasses
import itertools
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mtpgo.data.synth.cli import apply_overrides
from mtpgo.data.synth.demand import DrawnType, draw_types, routes_xml
from mtpgo.data.synth.generate import recording_seeds
from mtpgo.data.synth.highd_writer import highway_geometry
from mtpgo.data.synth.kinematics import crop_tracks, smooth_derivatives, to_trajectories
from mtpgo.data.synth.neighbours import neighbours
from mtpgo.data.synth.network import build_network, roundabout_plain_xml
from mtpgo.data.synth.scenarios import SCENARIOS, HighwayScenario, RoundaboutScenario, get_scenario

DT = 0.04


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 8, 13, 60])
def test_smooth_derivatives_exact_on_polynomials(n: int) -> None:
    t = np.arange(n) * DT
    # the local fit reproduces polynomials up to its order: cubics for n >= 5, quadratics for 3-4 samples,
    # lines for 2, constants for 1
    coef = {1: [2.0], 2: [2.0, 3.0], 3: [2.0, 3.0, -1.5], 4: [2.0, 3.0, -1.5]}.get(n, [2.0, 3.0, -1.5, 0.7])
    x = sum(c * t**k for k, c in enumerate(coef))
    v = sum(k * c * t ** (k - 1) for k, c in enumerate(coef) if k >= 1) + 0 * t
    a = sum(k * (k - 1) * c * t ** (k - 2) for k, c in enumerate(coef) if k >= 2) + 0 * t
    p, dp, ddp = smooth_derivatives(x, DT)
    np.testing.assert_allclose(p, x, atol=1e-9)
    np.testing.assert_allclose(dp, v, atol=1e-7)
    np.testing.assert_allclose(ddp, a, atol=1e-5)


def _fcd(angle: float, xs: np.ndarray, ys: np.ndarray, vehicle: str = "v0") -> pd.DataFrame:
    n = len(xs)
    return pd.DataFrame(
        {
            "vehicle": vehicle,
            "x_front": xs,
            "y_front": ys,
            "angle": angle,
            "vtype": "car_0",
            "speed": 0.0,
            "accel": 0.0,
            "frame": np.arange(n),
        }
    )


@pytest.mark.parametrize(
    ("angle", "psi", "direction"),
    [(0.0, np.pi / 2, (0.0, 1.0)), (90.0, 0.0, (1.0, 0.0)), (180.0, -np.pi / 2, (0.0, -1.0))],
)
def test_front_bumper_and_compass_angle_become_centre_and_heading(
    angle: float, psi: float, direction: tuple[float, float]
) -> None:
    """SUMO: x, y = front bumper, angle clockwise from north. Ours: box centre, heading CCW from +x."""
    types = [DrawnType("car_0", SCENARIOS["highway"].vehicle_types[0], 4.0, 1.8, 1.0)]
    t = np.arange(20) * DT
    fx, fy = 5.0 + 10.0 * t * direction[0], -2.0 + 10.0 * t * direction[1]
    traj = to_trajectories(_fcd(angle, fx, fy), types, DT)
    np.testing.assert_allclose(traj["x"], fx - 2.0 * direction[0], atol=1e-9)
    np.testing.assert_allclose(traj["y"], fy - 2.0 * direction[1], atol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (traj["psi"] - psi))), 0.0, atol=1e-9)
    np.testing.assert_allclose(traj["vx"], 10.0 * direction[0], atol=1e-7)
    np.testing.assert_allclose(traj["vy"], 10.0 * direction[1], atol=1e-7)
    np.testing.assert_allclose(traj[["ax", "ay"]], 0.0, atol=1e-5)
    assert (traj["length"] == 4.0).all() and (traj["width"] == 1.8).all()


def test_crop_tracks_numbers_visits_by_first_frame() -> None:
    traj = pd.DataFrame({"vehicle": ["b"] * 6 + ["a"] * 3, "frame": [0, 1, 2, 3, 4, 5, 2, 3, 4]})
    inside = np.array([True, True, False, False, True, True, True, True, True])
    out = crop_tracks(traj, inside, first_id=1)
    # b's two visits (frames 0-1 and 4-5) are two tracks; a starts at frame 2: id order b, a, b
    assert out.groupby("track")["vehicle"].first().to_dict() == {1: "b", 2: "a", 3: "b"}
    assert out.groupby("track")["frame"].apply(list).to_dict() == {1: [0, 1], 2: [2, 3, 4], 3: [4, 5]}


def test_neighbours_known_scene() -> None:
    """Lanes 6 (left) and 7, one frame, direction 2 (+x), cars 4 m long; left lane = id - 1."""
    s = np.array([0.0, 10.0, 30.0, 2.0, 20.0, -20.0])
    lane = np.array([7, 7, 7, 6, 6, 6])
    track = np.arange(1, 7)
    left = np.where(lane == 7, 6, 0)
    right = np.where(lane == 6, 7, 0)
    nb = neighbours(np.zeros(6, np.int64), lane, s, np.full(6, 4.0), track, left, right)
    assert nb["precedingId"].tolist() == [2, 3, 0, 5, 0, 4]
    assert nb["followingId"].tolist() == [0, 1, 2, 6, 4, 0]
    # car 1 (s=0): car 4 (s=2) overlaps it on the left, car 5 is ahead, car 6 behind
    assert nb["leftAlongsideId"].tolist() == [4, 0, 0, 0, 0, 0]
    assert nb["leftPrecedingId"].tolist() == [5, 5, 0, 0, 0, 0]
    assert nb["leftFollowingId"].tolist() == [6, 4, 5, 0, 0, 0]
    assert nb["rightAlongsideId"].tolist() == [0, 0, 0, 1, 0, 0]
    assert nb["rightPrecedingId"].tolist() == [0, 0, 0, 2, 3, 1]
    assert nb["rightFollowingId"].tolist() == [0, 0, 0, 0, 2, 0]


@pytest.mark.parametrize(
    ("lanes", "ids"), [(3, [2, 3, 4, 6, 7, 8]), (2, [2, 3, 5, 6]), (4, [2, 3, 4, 5, 7, 8, 9, 10])]
)
def test_highd_lane_ids(lanes: int, ids: list[int]) -> None:
    geo = highway_geometry(HighwayScenario(lanes=lanes))
    marks = geo.upper_markings + geo.lower_markings
    assert len(geo.upper_markings) == len(geo.lower_markings) == lanes + 1
    assert list(marks) == sorted(marks)
    centres = [
        (a + b) / 2 for m in (geo.upper_markings, geo.lower_markings) for a, b in itertools.pairwise(m)
    ]
    assert geo.lane_ids(np.array(centres)).tolist() == ids
    assert geo.upper_markings[0] == pytest.approx(3.0) and geo.height == pytest.approx(2 * geo.y_top)


def test_recording_seeds_are_stable_and_distinct() -> None:
    a = recording_seeds(7, 5)
    assert a == recording_seeds(7, 5) and len(set(a)) == 5
    assert all(0 <= s < 2**31 for s in a)
    assert a[:3] == recording_seeds(7, 3)
    assert recording_seeds(8, 5) != a


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_registry_scenarios_build_and_draw_types(name: str, tmp_path: Path) -> None:
    scn = get_scenario(name)
    drawn = draw_types(scn.vehicle_types, np.random.default_rng(0))
    assert sum(d.probability for d in drawn) == pytest.approx(1.0)
    for d in drawn:
        assert d.cls.length[0] <= d.length <= d.cls.length[1] and d.cls.width[0] <= d.width <= d.cls.width[1]
    assert len({d.cls.label for d in drawn}) >= 2, "mixed classes"
    routes = ET.fromstring(routes_xml(scn, drawn, 60.0))
    assert {v.get("id") for v in routes.iter("vType")} == {d.sumo_id for d in drawn}
    assert all(v.get("laneChangeModel") == "SL2015" for v in routes.iter("vType"))
    net = ET.fromstring(build_network(scn, tmp_path).read_text())
    lanes = [lane for e in net.iter("edge") if e.get("function") != "internal" for lane in e.iter("lane")]
    if isinstance(scn, RoundaboutScenario):
        assert len(list(net.iter("roundabout"))) == 1
        ring = [e for e in net.iter("edge") if (e.get("id") or "").startswith("ring")]
        assert ring and all(len(list(e.iter("lane"))) == 1 for e in ring), "single-lane ring"
        flows = {(f.get("from"), f.get("to")) for f in routes.iter("flow")}
        n = len(scn.arm_angles)
        assert flows == {(f"in{i}", f"out{j}") for i in range(n) for j in range(n)}
    else:
        assert len(lanes) == 2 * 3 * scn.lanes


def test_roundabout_radius_and_bad_arms() -> None:
    scn = RoundaboutScenario(diameter=44.0, ring_lane_width=4.0)
    assert scn.ring_radius == 20.0 and scn.half_extent == 22.0 + scn.visible_arm
    with pytest.raises(ValueError, match="arm_spread"):
        roundabout_plain_xml(dataclasses.replace(scn, arm_angles=(0.0, 30.0, 180.0)))
    with pytest.raises(ValueError, match="arm_flow"):
        routes_xml(dataclasses.replace(scn, arm_flow=(100.0,)), [], 10.0)


def test_unknown_scenario_and_overrides() -> None:
    with pytest.raises(ValueError, match="valid: highway, roundabout"):
        get_scenario("motorway")
    scn = apply_overrides(
        get_scenario("highway"), ["length=500", "flow=1000,2000", "lanes=2", "speed_limit=30"]
    )
    assert isinstance(scn, HighwayScenario)
    assert (scn.length, scn.flow, scn.lanes, scn.speed_limit) == (500.0, (1000.0, 2000.0), 2, 30.0)
    assert apply_overrides(scn, ["speed_limit=none"]).speed_limit is None  # type: ignore[union-attr]
    with pytest.raises(ValueError, match="lead_in"):
        apply_overrides(scn, ["lenght=500"])
    with pytest.raises(ValueError, match="NAME=VALUE"):
        apply_overrides(scn, ["vehicle_types=1"])
