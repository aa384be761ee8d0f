"""Physical sanity of the synthetic traffic (highD-like ranges), checked with the data report's
:func:`~mtpgo.data.report.recording_stats` and with the highD neighbour columns."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import sumolib
from _synth_runs import HighwayRun, RoundaboutRun

from mtpgo.data.readers import read_recordings
from mtpgo.data.report import RecordingStats, recording_stats
from mtpgo.data.synth.highd_writer import highway_geometry
from mtpgo.data.synth.network import highway_recorded_edges

FRAME_RATE = 25.0


def _stats(root: object, dataset: str, centre: tuple[float, float] | None = None) -> RecordingStats:
    (rec,) = read_recordings(root, dataset, centre)  # type: ignore[arg-type]
    return recording_stats(rec)


def _common_checks(st: RecordingStats) -> None:
    assert st.lat_speed_max < 2.0, "lateral speed within highD-like lane changes"
    assert st.accel_p99 < 3.0, "|a| mostly below 3 m/s^2"
    assert st.overlaps == 0, "no two vehicle boxes intersect"
    # no teleports: the largest per-frame move is what the fastest vehicle covers in a frame
    assert st.max_jump_m <= st.speed_max / FRAME_RATE + 0.05
    assert st.pos_vel_mismatch_p99 < 0.05, "velocities are the derivative of the positions"


def test_highway_physics(highway_run: HighwayRun) -> None:
    st = _stats(highway_run.root, "highd")
    _common_checks(st)
    assert st.tracks > 30 and st.speed_max < 50.0


def test_roundabout_physics(roundabout_run: RoundaboutRun) -> None:
    h = roundabout_run.scn.half_extent
    st = _stats(roundabout_run.root, "round", (h, -h))
    _common_checks(st)
    assert st.yaw_rate_max < 1.2
    assert st.speed_max < roundabout_run.scn.arm_speed * 1.15


def test_highway_lane_changes_are_smooth(highway_run: HighwayRun) -> None:
    t, meta = highway_run.rec.tracks, highway_run.rec.tracks_meta
    changers = meta.loc[meta["numLaneChanges"] > 0, "id"]
    assert len(changers) >= 3, "some vehicles change lanes"
    lc = t[t["id"].isin(changers)]
    assert lc["yVelocity"].abs().max() > 0.3
    # the sublane model ramps lateral speed (no instant steps as with --lanechange.duration)
    dvy = lc.groupby("id")["yVelocity"].diff().abs()
    assert dvy.max() < 0.1


def test_highway_speeds_are_heterogeneous(highway_run: HighwayRun) -> None:
    meta = highway_run.rec.tracks_meta
    cars, trucks = meta[meta["class"] == "Car"], meta[meta["class"] == "Truck"]
    assert len(cars) > 10 and len(trucks) > 2
    assert cars["meanXVelocity"].std() > 1.5
    assert trucks["meanXVelocity"].mean() < cars["meanXVelocity"].mean() - 3.0
    assert set(meta["drivingDirection"]) == {1, 2}


def test_highway_neighbours_are_consistent(highway_run: HighwayRun) -> None:
    t = highway_run.rec.tracks
    meta = highway_run.rec.tracks_meta.set_index("id")
    t = t.assign(direction=t["id"].map(meta["drivingDirection"]))
    t = t.assign(s=np.where(t["direction"] == 2, 1.0, -1.0) * (t["x"] + t["width"] / 2.0))
    key = t.set_index(["frame", "id"])
    pre = t[t["precedingId"] > 0]
    other = key.loc[list(zip(pre["frame"], pre["precedingId"], strict=True))]
    assert (other["laneId"].to_numpy() == pre["laneId"].to_numpy()).all()
    assert (other["s"].to_numpy() > pre["s"].to_numpy()).all(), "the preceding vehicle is ahead"
    # boxes of consecutive vehicles in a lane never intersect: a positive gap (distance headway)
    assert (pre["dhw"] > 0).all()
    assert (other["followingId"].to_numpy() == pre["id"].to_numpy()).all()
    assert np.allclose(pre["precedingXVelocity"], other["xVelocity"])
    for side, step in (("left", {1: 1, 2: -1}), ("right", {1: -1, 2: 1})):
        rows = t[t[f"{side}PrecedingId"] > 0]
        o = key.loc[list(zip(rows["frame"], rows[f"{side}PrecedingId"], strict=True))]
        assert (
            o["laneId"].to_numpy() == rows["laneId"].to_numpy() + rows["direction"].map(step).to_numpy()
        ).all()
        front = rows["s"].to_numpy() + rows["width"].to_numpy() / 2.0
        assert (o["s"].to_numpy() - o["width"].to_numpy() / 2.0 > front).all()
    assert (t["leftAlongsideId"] > 0).any() or (t["rightAlongsideId"] > 0).any()


def test_highway_lanes_match_the_sumo_network(highway_run: HighwayRun, tmp_path: object) -> None:
    """The markings written to the recording meta bound the lanes SUMO actually drove on."""
    geo = highway_geometry(highway_run.scn)
    path = tmp_path / "net.net.xml"  # type: ignore[operator]
    path.write_text(highway_run.sim.net_file)
    net = sumolib.net.readNet(str(path))
    centres = []
    for edge_id in highway_recorded_edges(highway_run.scn, highway_run.sim.net_file):
        for lane in net.getEdge(edge_id).getLanes():
            (_, y0), (_, y1) = lane.getShape()[0], lane.getShape()[-1]
            assert y0 == pytest.approx(y1)
            centres.append(geo.y_top - y0)
            lo, hi = centres[-1] - lane.getWidth() / 2.0, centres[-1] + lane.getWidth() / 2.0
            marks = np.array(geo.upper_markings + geo.lower_markings)
            assert np.min(np.abs(marks - lo)) < 1e-6 and np.min(np.abs(marks - hi)) < 1e-6
    assert sorted(geo.lane_ids(np.array(centres)).tolist()) == [2, 3, 4, 6, 7, 8]


def test_roundabout_traffic_uses_every_arm(roundabout_run: RoundaboutRun) -> None:
    run = roundabout_run
    h = run.scn.half_extent
    t = run.rec.tracks
    ends = t.groupby("trackId").agg(
        x0=("xCenter", "first"), y0=("yCenter", "first"), x1=("xCenter", "last"), y1=("yCenter", "last")
    )
    arms = np.radians(sorted(run.scn.arm_angles))

    def arm_of(x: pd.Series, y: pd.Series) -> np.ndarray:
        ang = np.arctan2(y + h, x - h)
        return np.argmin(np.abs(np.angle(np.exp(1j * (ang.to_numpy()[:, None] - arms[None, :])))), axis=1)

    at_edge = lambda x, y: (np.maximum(np.abs(x - h), np.abs(y + h)) > h - 2.0).to_numpy()  # noqa: E731
    entering = arm_of(ends["x0"], ends["y0"])[at_edge(ends["x0"], ends["y0"])]
    leaving = arm_of(ends["x1"], ends["y1"])[at_edge(ends["x1"], ends["y1"])]
    assert set(entering) == set(leaving) == set(range(len(arms)))
    # counter-clockwise ring: on the ring, the velocity turns left about the centre
    r = np.hypot(t["xCenter"] - h, t["yCenter"] + h)
    ring = t[(r - run.scn.ring_radius).abs() < 1.0]
    cross = (ring["xCenter"] - h) * ring["yVelocity"] - (ring["yCenter"] + h) * ring["xVelocity"]
    assert (cross > 0).mean() > 0.98
    assert "car" in set(run.rec.tracks_meta["class"])
