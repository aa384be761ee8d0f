"""Incidents of the highway generator: a broken-down vehicle blocks a lane and the traffic queues."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mtpgo.data.synth.demand import draw_types, routes_xml
from mtpgo.data.synth.highd_writer import highd_recording
from mtpgo.data.synth.kinematics import to_trajectories
from mtpgo.data.synth.ramps import stop_edge
from mtpgo.data.synth.scenarios import HighwayScenario, Incident, OnRamp
from mtpgo.data.synth.simulate import FRAME_RATE, simulate
from mtpgo.data.synth.sites import SITE_FAMILIES, HighwayRanges, draw_site, site_rngs

# a stop on the slow lane of the lower road at 300 m, from the warm-up on, in dense traffic
BLOCKED = HighwayScenario(
    lanes=2, warmup=30.0, flow=(1700.0, 1700.0), incident=Incident(1, 0, 300.0, -28.0, 60.0)
)


def test_drawn_incidents_respect_their_ranges() -> None:
    r = SITE_FAMILIES["highway"].ranges
    assert isinstance(r, HighwayRanges)
    sites = [draw_site("highway", rng, k) for k, rng in enumerate(site_rngs(8, 200))]
    incidents = [s.incident for s in sites if isinstance(s, HighwayScenario) and s.incident is not None]
    assert 0.15 < len(incidents) / len(sites) < 0.35  # incident_probability = 0.25
    for s in sites:
        assert isinstance(s, HighwayScenario)
        if s.incident is None:
            continue
        inc = s.incident
        assert inc.road in (0, 1) and 0 <= inc.lane < s.lanes
        for value, name in ((inc.position, "position"), (inc.depart, "depart"), (inc.duration, "duration")):
            lo, hi = getattr(r, f"incident_{name}")
            assert lo <= value <= hi, f"incident {name} = {value} outside {(lo, hi)}"
        routes_xml(s, draw_types(s.vehicle_types, np.random.default_rng(0)), 60.0)  # it can be written
    assert {i.road for i in incidents} == {0, 1}


def test_the_stop_lies_on_the_lane_of_its_edge() -> None:
    assert stop_edge(BLOCKED, 1, 300.0) == ("lower_rec", 315.0, 0)
    ramp = dataclasses.replace(BLOCKED, on_ramps=(None, OnRamp(50.0, 150.0, 500.0)))
    assert stop_edge(ramp, 1, 100.0) == ("lower_aux0", 50.0, 1)  # main lane 0 is SUMO lane 1 there
    assert stop_edge(ramp, 1, 300.0) == ("lower_rec1", 100.0, 0)
    assert stop_edge(ramp, 1, 205.0) == ("lower_rec1", 10.0, 0)  # clear of the junction
    types = draw_types(ramp.vehicle_types, np.random.default_rng(0))
    xml = routes_xml(dataclasses.replace(ramp, incident=Incident(1, 1, 100.0, 5.0, 30.0)), types, 90.0)
    assert '<stop lane="lower_aux0_2" endPos="50.00" duration="30.00"/>' in xml
    assert '<vehicle id="incident" type="car_0" depart="35.00" route="lower"' in xml
    with pytest.raises(ValueError, match=r"incident: road must be 0 or 1, lane in 0\.\.1"):
        routes_xml(dataclasses.replace(BLOCKED, incident=Incident(1, 2, 300.0, 0.0, 30.0)), types, 90.0)
    with pytest.raises(ValueError, match=r"incident: depart = -40\.0 s lies before the warm-up"):
        routes_xml(dataclasses.replace(BLOCKED, incident=Incident(1, 0, 300.0, -40.0, 30.0)), types, 90.0)
    with pytest.raises(ValueError, match="position 450 m is not inside the recorded section"):
        stop_edge(BLOCKED, 0, 450.0)


def _lower_road_tracks(scn: HighwayScenario, frames: int, workdir: Path) -> pd.DataFrame:
    sim = simulate(scn, frames + 1, 5, workdir)
    traj = to_trajectories(sim.fcd, sim.types, 1.0 / FRAME_RATE)
    labels = {d.sumo_id: d.cls.label for d in sim.types}
    tracks = highd_recording(traj, labels, scn, 1, frames, np.random.default_rng(5)).tracks
    return tracks[tracks["laneId"] >= 5]  # lanes 2, 3 upper, 5, 6 lower


def test_a_blocked_lane_makes_the_traffic_queue(tmp_path: Path) -> None:
    """20 s of SUMO, with and without the incident: the car stands where it stopped, the traffic
    behind it queues."""
    frames = 20 * 25
    blocked = _lower_road_tracks(BLOCKED, frames, tmp_path / "blocked")
    free = _lower_road_tracks(dataclasses.replace(BLOCKED, incident=None), frames, tmp_path / "free")
    xc = blocked["x"] + blocked["width"] / 2.0
    standing = blocked[(blocked["xVelocity"].abs() < 0.05) & (xc - 300.0).abs().lt(5.0)]
    assert standing.groupby("id").size().max() > 300  # it stands from about frame 50 on
    upstream = blocked[xc.lt(290.0)]
    slow = (upstream["xVelocity"].abs() < 5.0).mean()
    assert slow > 0.1 and (free["xVelocity"].abs() < 5.0).mean() < 0.01, f"queue share {slow:.3f}"
