"""On- and off-ramps of the highway generator: drawn ranges, network, markings, a real SUMO run."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import sumolib
from _synth_cli import tree_bytes

from mtpgo.cli import main
from mtpgo.data.readers import read_recordings
from mtpgo.data.report import recording_stats
from mtpgo.data.synth.generate import synthesize, synthesize_sites
from mtpgo.data.synth.highd_writer import highway_geometry
from mtpgo.data.synth.images import HIGHD_METERS_PER_PIXEL, highway_image
from mtpgo.data.synth.network import build_network, highway_plain_xml, highway_recorded_edges
from mtpgo.data.synth.ramps import AuxLane, aux_lanes
from mtpgo.data.synth.scenarios import HighwayScenario, OffRamp, OnRamp
from mtpgo.data.synth.sites import SITE_FAMILIES, HighwayRanges, draw_site, site_rngs

SEED = 4242
# separate acceleration and deceleration lanes on the upper road, one weaving lane on the lower one
RAMPS = HighwayScenario(
    lanes=2,
    warmup=30.0,
    flow=(1800.0, 1800.0),
    on_ramps=(OnRamp(50.0, 150.0, 700.0), OnRamp(40.0, 200.0, 700.0)),
    off_ramps=(OffRamp(380.0, 100.0, 0.25), OffRamp(340.0, 140.0, 0.35)),
)


def _within(value: float, r: tuple[float, float], name: str) -> None:
    assert r[0] - 1e-3 <= value <= r[1] + 1e-3, f"{name} = {value} outside {r}"


@pytest.mark.parametrize("family", ["highway", "highway-out"])
def test_drawn_ramps_respect_their_ranges(family: str) -> None:
    r = SITE_FAMILIES[family].ranges
    assert isinstance(r, HighwayRanges)
    sites = [draw_site(family, rng, k) for k, rng in enumerate(site_rngs(3, 200))]
    kinds = set()
    for s in sites:
        assert isinstance(s, HighwayScenario)
        _within(s.ramp_speed * 3.6, (r.ramp_speed_kmh[0], max(r.ramp_speed_kmh)), "ramp speed")
        assert s.ramp_speed <= s.road_speed
        for road in (0, 1):
            on, off = s.on_ramps[road], s.off_ramps[road]
            if on is not None:
                _within(on.start, r.acceleration_start, "acceleration lane start")
                _within(on.length, r.acceleration_length, "acceleration lane length")
                _within(on.flow, r.ramp_lane_flow, "on-ramp flow")
            if off is not None:
                _within(s.length - off.end, r.deceleration_end, "deceleration lane end")
                _within(off.length, r.deceleration_length, "deceleration lane length")
                _within(off.share, r.exit_share, "exit share")
            aux = aux_lanes(s, road)  # every drawn site can be built
            kinds.add((on is not None, off is not None, len(aux)))
    # every combination of ramps, and both a weaving lane and separate lanes where a road has two ramps
    assert kinds == {(False, False, 0), (True, False, 1), (False, True, 1), (True, True, 1), (True, True, 2)}


def test_ramps_do_not_change_the_other_drawn_values() -> None:
    """The ramps are drawn last: a site's lanes, speeds and demand are those it had before ramps."""
    no_ramps = dataclasses.replace(
        SITE_FAMILIES["highway"].ranges, on_ramp_probability=0.0, off_ramp_probability=0.0
    )
    assert isinstance(no_ramps, HighwayRanges)
    from mtpgo.data.synth.sites import _highway

    for k, (a, b) in enumerate(zip(site_rngs(5, 20), site_rngs(5, 20), strict=True)):
        with_ramps, without = draw_site("highway", a, k), _highway(no_ramps, b, k)
        assert isinstance(with_ramps, HighwayScenario)
        assert dataclasses.replace(with_ramps, on_ramps=(None, None), off_ramps=(None, None)) == (
            dataclasses.replace(without, ramp_speed=with_ramps.ramp_speed)
        )


def test_auxiliary_lanes_and_their_errors() -> None:
    assert aux_lanes(RAMPS, 0) == (AuxLane(50.0, 200.0, True, False), AuxLane(280.0, 380.0, False, True))
    assert aux_lanes(RAMPS, 1) == (AuxLane(40.0, 340.0, True, True),)  # 240 + 40 > 200: one lane
    assert aux_lanes(HighwayScenario(), 0) == ()
    with pytest.raises(ValueError, match=r"on_ramps\[1\]: its lane runs from 300 to 450 m; it must lie"):
        aux_lanes(dataclasses.replace(RAMPS, on_ramps=(None, OnRamp(300.0, 150.0, 500.0))), 1)
    too_close = dataclasses.replace(RAMPS, off_ramps=(OffRamp(80.0, 60.0, 0.1), None))
    with pytest.raises(ValueError, match="road 0: the off-ramp leaves at 80 m, less than weave_gap = 40 m"):
        aux_lanes(too_close, 0)


def test_ramp_lanes_connect_as_documented(tmp_path: Path) -> None:
    net = sumolib.net.readNet(str(build_network(RAMPS, tmp_path)))

    def successors(lane: str) -> list[str]:
        return sorted(c.getToLane().getID() for c in net.getLane(lane).getOutgoing())

    # upper road: the acceleration lane (lane 0 of aux0) ends; the deceleration lane opens beside
    # the slow lane
    assert successors("upper_on_0") == ["upper_aux0_0"]
    assert successors("upper_aux0_0") == []
    assert successors("upper_aux0_1") == ["upper_rec1_0"]
    assert successors("upper_rec1_0") == ["upper_aux1_1"]  # exiting vehicles change lanes into aux1_0
    assert successors("upper_aux1_0") == ["upper_off_0"]
    # lower road: one weaving lane from the on-ramp to the off-ramp
    assert successors("lower_on_0") == ["lower_aux0_0"] and successors("lower_aux0_0") == ["lower_off_0"]
    recorded = set(highway_recorded_edges(RAMPS, (tmp_path / "net.net.xml").read_text()))
    assert {"upper_on", "upper_off", "lower_aux0", "lower_rec1", "upper_onin"} <= recorded
    assert {":l2_0", ":u3_0", ":uon1_0"} <= recorded  # where the lanes begin, end and ramps join
    assert not {"upper_in", "lower_out"} & recorded
    # without ramps nothing changes: the three edges per road and no lane connections
    _, edges, connections = highway_plain_xml(HighwayScenario())
    assert edges.count("<edge ") == 6 and "lower_rec" in edges and connections.count("<connection ") == 0


def test_markings_list_the_auxiliary_lane(tmp_path: Path) -> None:
    """Each road's markings get the auxiliary lane's outer edge; they bound the lanes SUMO built."""
    geo = highway_geometry(RAMPS)
    assert geo.lanes == (3, 3) and len(geo.upper_markings) == len(geo.lower_markings) == 4
    assert geo.aux_spans == (((40.0, 140.0), (220.0, 370.0)), ((40.0, 340.0),))  # image x
    net = sumolib.net.readNet(str(build_network(RAMPS, tmp_path)))
    marks = np.array(geo.upper_markings + geo.lower_markings)
    for edge in ("upper_aux0", "upper_aux1", "lower_aux0"):
        for lane in net.getEdge(edge).getLanes():
            y = geo.y_top - lane.getShape()[0][1]
            for border in (y - lane.getWidth() / 2.0, y + lane.getWidth() / 2.0):
                assert np.min(np.abs(marks - border)) < 1e-6
    # ids: upper 2 (auxiliary), 3, 4; lower 6, 7, 8 (auxiliary); beyond the outer markings 1 and 9
    ys = np.array([geo.upper_markings[0] - 1.0, *(geo.upper_markings[:-1] + np.diff(geo.upper_markings) / 2)])
    assert geo.lane_ids(ys).tolist() == [1, 2, 3, 4]
    assert geo.lane_ids(np.array([geo.lower_markings[-1] - 1.0, geo.lower_markings[-1] + 1.0])).tolist() == [
        8,
        9,
    ]
    assert geo.height >= geo.lower_markings[-1] + RAMPS.ramp_offset  # the ramps lie inside the image
    # the image shows the auxiliary lane only along its spans: asphalt at x = 100 m, grass at 400 m
    image = np.asarray(highway_image(geo).convert("RGB")).astype(int)
    v = round((geo.lower_markings[-2] + geo.lower_markings[-1]) / 2.0 / HIGHD_METERS_PER_PIXEL)
    grey = lambda u: abs(image[v, u, 0] - image[v, u, 1]) < 10  # noqa: E731
    assert grey(round(100.0 / HIGHD_METERS_PER_PIXEL)) and not grey(round(400.0 / HIGHD_METERS_PER_PIXEL))


@pytest.fixture(scope="module")
def ramp_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three 20-second recordings of ``RAMPS`` on two worker processes."""
    out = tmp_path_factory.mktemp("ramps") / "highD-dataset-v1.0"
    synthesize(RAMPS, 1.0, SEED, out, recordings=3, workers=2)
    return out


def test_same_seed_same_bytes_with_ramps(ramp_dir: Path, tmp_path: Path) -> None:
    synthesize(RAMPS, 1.0, SEED, tmp_path, recordings=3, workers=1)
    assert tree_bytes(tmp_path) == tree_bytes(ramp_dir)


def test_tracks_enter_from_and_leave_to_the_ramps(ramp_dir: Path) -> None:
    geo = highway_geometry(RAMPS)
    ramp_region = {1: 1, 2: 2 + geo.lanes[0] + geo.lanes[1] + 1}  # beyond the outer marking
    aux_lane = {1: 2, 2: 1 + len(geo.upper_markings) + geo.lanes[1]}
    entered, left = {1: 0, 2: 0}, {1: 0, 2: 0}
    for rid in (1, 2, 3):
        tracks = pd.read_csv(ramp_dir / "data" / f"{rid:02d}_tracks.csv")
        meta = pd.read_csv(ramp_dir / "data" / f"{rid:02d}_tracksMeta.csv").set_index("id")
        direction = tracks["id"].map(meta["drivingDirection"])
        lanes = tracks.assign(direction=direction).groupby("id")
        for _, t in lanes:
            d, ids = int(t["direction"].iloc[0]), t["laneId"].to_numpy()
            road = ids != ramp_region[d]  # on the road (a main or the auxiliary lane)
            entered[d] += int(ids[0] == ramp_region[d] and road.any())
            left[d] += int(ids[-1] == ramp_region[d] and road.any())
        # a vehicle on an auxiliary lane is where that lane (or its ramp's curve) is, with no right lane
        on_aux = tracks[tracks["laneId"] == tracks["id"].map(meta["drivingDirection"]).map(aux_lane)]
        assert len(on_aux) > 0 and (on_aux["rightPrecedingId"] == 0).all()
        x = on_aux["x"] + on_aux["width"] / 2.0
        lo = min(a for spans in geo.aux_spans for a, _ in spans) - RAMPS.ramp_curve
        hi = max(b for spans in geo.aux_spans for _, b in spans) + RAMPS.ramp_curve
        assert x.between(lo, hi).all()
    assert min(entered.values()) > 0 and min(left.values()) > 0, (entered, left)


def test_prepare_reads_the_ramp_recordings(
    ramp_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recordings = list(read_recordings(ramp_dir, "highd"))
    assert [len(r.roads[d].lane_markings) for r in recordings[:1] for d in (1, 2)] == [4, 4]  # type: ignore[union-attr]
    site = json.loads((ramp_dir / "synth.json").read_text())["site"]
    assert site["ramps"]["lower"]["auxLanes"] == [[40.0, 340.0]]
    assert site["ramps"]["upper"]["offRamp"] == {"end": 380.0, "length": 100.0, "share": 0.25}
    args = ["data", "prepare", "--dataset", "highd", "--raw", str(ramp_dir), "--out", str(tmp_path)]
    assert main([*args, "--workers", "1", "--stride", "5"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert sum(summary["samples"].values()) > 0


@pytest.mark.slow
def test_drawn_highway_sites_hold_up(tmp_path: Path) -> None:
    """Six drawn highway sites of a minute each (ramps on ten of the twelve roads, one incident): the
    physics stays in range, no boxes overlap, and the ramps carry traffic into and out of the image."""
    summaries = synthesize_sites("highway", 6, 6.0, 1, tmp_path, workers=2)
    assert len(summaries) == 6
    manifest = json.loads((tmp_path / "synth.json").read_text())
    ramps = [
        p
        for r in manifest["recordings"]
        for p in (r["parameters"]["on_ramps"] + r["parameters"]["off_ramps"])
    ]
    assert sum(p is not None for p in ramps) >= 6
    for rec in read_recordings(tmp_path, "highd"):
        st = recording_stats(rec, frame_step=2)
        # |vy| reaches ~0.1 x speed on the ramp S-curves (6 m over 90 m), 1 m/s in lane changes
        assert st.overlaps == 0 and st.lat_speed_p99 < 2.5 and st.lat_speed_max < 4.0
        assert st.accel_p99 < 3.5 and st.accel_max < 12.0
        assert st.max_jump_m <= st.speed_max / 25.0 + 0.05 and st.pos_vel_mismatch_p99 < 0.05
    entered = left = 0
    for r in manifest["recordings"]:
        site, rid = r["site"], r["recordingId"]
        tracks = pd.read_csv(tmp_path / "data" / f"{rid:02d}_tracks.csv")
        beyond = {1, 1 + len(site["upperLaneMarkings"]) + len(site["lowerLaneMarkings"])}
        ids = tracks.groupby("id")["laneId"]
        on_road = (~tracks["laneId"].isin(beyond)).groupby(tracks["id"]).any()
        entered += int((ids.first().isin(beyond) & on_road).sum())
        left += int((ids.last().isin(beyond) & on_road).sum())
    assert entered > 5 and left > 20, (entered, left)
