"""The site sampler: drawn values inside their documented ranges, seeded, written to ``synth.json``."""

from __future__ import annotations

import dataclasses
import json
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from _synth_cli import run_synth, tree_bytes

from mtpgo.data.synth.generate import site_info
from mtpgo.data.synth.scenarios import HighwayScenario, OffRamp, OnRamp, RoundaboutScenario
from mtpgo.data.synth.sites import (
    SITE_FAMILIES,
    DriverRanges,
    HighwayRanges,
    RoundaboutRanges,
    draw_site,
    site_rngs,
)
from mtpgo.data.synth.vehicles import VehicleType

DRAWS = 150


def _within(value: float, r: tuple[float, float], name: str) -> None:
    assert r[0] - 1e-3 <= value <= r[1] + 1e-3, f"{name} = {value} outside {r}"


def _check_drivers(types: tuple[VehicleType, ...], d: DriverRanges) -> None:
    lc = dict(types[0].lc_params)
    assert set(lc) == {"lcSpeedGain", "lcCooperative", "lcAssertive"}
    _within(lc["lcSpeedGain"], d.lc_speed_gain, "lcSpeedGain")
    _within(lc["lcCooperative"], d.lc_cooperative, "lcCooperative")
    _within(lc["lcAssertive"], d.lc_assertive, "lcAssertive")
    assert all(t.lc_params == types[0].lc_params for t in types), "one driver population per site"


def _check_roundabout(s: RoundaboutScenario, r: RoundaboutRanges) -> None:
    n = len(s.arm_angles)
    assert n in r.arms
    _within(s.diameter, r.diameter, "diameter")
    _within(s.ring_lane_width, r.ring_lane_width, "ring_lane_width")
    for name in ("flare", "entry_angle", "splitter_island", "lane_width"):
        _within(getattr(s, name), getattr(r, name), name)
    chord = 2 * s.ring_radius * np.sin(np.radians(s.arm_spread))
    _within(float(chord), r.entry_chord, "entry chord")
    gaps = np.diff([*s.arm_angles, s.arm_angles[0] + 360.0])
    assert (
        list(s.arm_angles) == sorted(s.arm_angles) and gaps.min() >= 2 * s.arm_spread + r.min_gap_deg - 0.02
    )
    assert len(s.arm_flow) == n and all(r.arm_flow[0] <= f <= r.arm_flow[1] for f in s.arm_flow)
    assert len(s.turn_probs) == n and sum(s.turn_probs) == pytest.approx(1.0, abs=1e-3)
    _within(s.ring_speed**2 / s.ring_radius, r.ring_lat_accel, "ring lateral acceleration")
    assert sum(t.share for t in s.vehicle_types) == pytest.approx(1.0, abs=1e-3)
    assert len(s.vehicle_types) == 6 and min(t.share for t in s.vehicle_types) > 0  # the full class mix
    _check_drivers(s.vehicle_types, r.drivers)


def _check_highway(s: HighwayScenario, r: HighwayRanges) -> None:
    drops = {max(1, s.lanes - d) for d in r.lanes_dropped}
    assert s.lanes in r.lanes and (s.lead_out_lanes is None or s.lead_out_lanes in drops)
    _within(s.lane_width, r.lane_width, "lane_width")
    assert s.speed_limit == s.road_speed
    _within(s.road_speed * 3.6, r.speed_limit_kmh, "speed limit")
    trucks = {t.vclass: t.share for t in s.vehicle_types}["truck"]
    _within(trucks, r.truck_share, "truck share")
    for flow in s.flow:
        _within(flow / s.lanes, r.lane_flow, "flow per lane")
    _check_drivers(s.vehicle_types, r.drivers)


@pytest.mark.parametrize("family", SITE_FAMILIES)
def test_drawn_sites_respect_their_ranges(family: str) -> None:
    ranges = SITE_FAMILIES[family].ranges
    sites = [draw_site(family, rng, k) for k, rng in enumerate(site_rngs(11, DRAWS))]
    assert [s.location_id for s in sites] == list(range(DRAWS))
    for s in sites:
        assert s.kind == SITE_FAMILIES[family].kind
        if isinstance(s, RoundaboutScenario):
            assert isinstance(ranges, RoundaboutRanges)
            _check_roundabout(s, ranges)
        else:
            assert isinstance(s, HighwayScenario) and isinstance(ranges, HighwayRanges)
            _check_highway(s, ranges)
    if SITE_FAMILIES[family].kind == "roundabout":  # every arm count and both ends of the diameters
        assert {len(s.arm_angles) for s in sites} == set(ranges.arms)  # type: ignore[union-attr]
    else:
        assert {s.lanes for s in sites} == set(ranges.lanes)  # type: ignore[union-attr]
        assert {s.lead_out_lanes is None for s in sites} == {True, False}  # with and without bottleneck


def test_out_of_range_families_lie_outside_the_training_ranges() -> None:
    train_r, out_r = SITE_FAMILIES["roundabout"].ranges, SITE_FAMILIES["roundabout-out"].ranges
    assert isinstance(train_r, RoundaboutRanges) and isinstance(out_r, RoundaboutRanges)
    assert not set(out_r.arms) & set(train_r.arms) and out_r.diameter[0] > train_r.diameter[1]
    train_h, out_h = SITE_FAMILIES["highway"].ranges, SITE_FAMILIES["highway-out"].ranges
    assert isinstance(train_h, HighwayRanges) and isinstance(out_h, HighwayRanges)
    assert not set(out_h.lanes) & set(train_h.lanes)
    assert (
        out_h.speed_limit_kmh[1] < train_h.speed_limit_kmh[0] and out_h.lane_width[1] < train_h.lane_width[0]
    )


def test_same_seed_same_sites_other_seed_other_sites() -> None:
    def draw(seed: int) -> list[object]:
        return [draw_site("roundabout", rng, k) for k, rng in enumerate(site_rngs(seed, 5))]

    assert draw(3) == draw(3)
    assert draw(3) != draw(4)
    with pytest.raises(ValueError, match="unknown site family 'motorway'; valid: highway, roundabout"):
        draw_site("motorway", np.random.default_rng(0), 0)


@pytest.mark.parametrize(("family", "first"), [("roundabout", 0), ("highway", 1)])
def test_sites_cli_is_seeded_parallel_and_writes_every_drawn_value(
    family: str, first: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Two sites of 6 s each (after the family's warm-up): serial and parallel runs write the same bytes."""
    runs = {}
    for name, seed, workers in (("a", "5", "1"), ("b", "5", "2"), ("c", "6", "2")):
        argv = ["--sites", "2", "--family", family, "--minutes", "0.2", "--seed", seed, "--workers", workers]
        assert run_synth([*argv, "--out", str(tmp_path / name)]) == 0
        runs[name] = tree_bytes(tmp_path / name)
    assert f"wrote 2 {family} site recordings" in capsys.readouterr().out
    assert runs["a"] == runs["b"], "same seed: identical files, whatever the number of workers"
    assert runs["a"]["synth.json"] != runs["c"]["synth.json"], "another seed: other sites"
    manifest = json.loads(runs["a"]["synth.json"])
    ranges = json.loads(json.dumps(dataclasses.asdict(SITE_FAMILIES[family].ranges)))
    assert manifest["family"] == family and manifest["ranges"] == ranges
    assert manifest["sumo"] == metadata.version("eclipse-sumo")
    recs = manifest["recordings"]
    assert [r["recordingId"] for r in recs] == [first, first + 1] == [r["locationId"] for r in recs]
    cls = RoundaboutScenario if family == "roundabout" else HighwayScenario
    for rec in recs:
        params = rec["parameters"]
        assert params["location_id"] == rec["locationId"]
        meta = pd.read_csv(tmp_path / "a" / "data" / f"{rec['recordingId']:02d}_recordingMeta.csv")
        assert int(meta["locationId"].iloc[0]) == rec["locationId"]
        assert rec["numTracks"] > 0
        # the geometry written is the geometry of the drawn parameters
        kwargs = {
            k: tuple(v) if isinstance(v, list) else v for k, v in params.items() if k != "vehicle_types"
        }
        if cls is HighwayScenario:
            for key, ramp in (("on_ramps", OnRamp), ("off_ramps", OffRamp)):
                kwargs[key] = tuple(None if d is None else ramp(**d) for d in kwargs[key])
        assert rec["site"] == json.loads(json.dumps(site_info(cls(**kwargs))))
    if family == "roundabout":
        locations = json.loads(runs["a"]["data/locations.json"])
        assert locations == {str(r["locationId"]): r["site"] for r in recs}
    assert recs[0]["parameters"] != recs[1]["parameters"], "each recording draws its own site"


def test_sites_cli_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = ["--out", str(tmp_path), "--minutes", "1"]
    assert run_synth(["--sites", "3", *out]) == 2
    assert "give --scenario (one site) or --sites N with --family" in capsys.readouterr().err
    assert run_synth(["--sites", "3", "--family", "highway", "--scenario", "highway", *out]) == 2
    assert run_synth(["--sites", "2", "--family", "highway", "--set", "lanes=2", *out]) == 2
    assert "--set applies to --scenario" in capsys.readouterr().err


def test_keep_must_select_a_site(tmp_path: Path) -> None:
    from mtpgo.data.synth.generate import synthesize_sites

    with pytest.raises(ValueError, match=r"keep=\[7\] selects none of the recording ids 0\.\.2"):
        synthesize_sites("roundabout", 3, 1.0, 0, tmp_path, keep={7})


def test_lane_drop_bottleneck_in_the_network() -> None:
    from mtpgo.data.synth.network import highway_plain_xml

    scn = HighwayScenario(lanes=3, lead_out_lanes=2)
    _, edges, _ = highway_plain_xml(scn)
    lanes = {
        line.split('id="')[1].split('"')[0]: line.split('numLanes="')[1][0]
        for line in edges.splitlines()[1:-1]
    }
    assert lanes == {
        f"{r}_{p}": "2" if p == "out" else "3" for r in ("lower", "upper") for p in ("in", "rec", "out")
    }
    with pytest.raises(ValueError, match=r"lead_out_lanes must lie in 1\.\.lanes \(3\), got 4"):
        highway_plain_xml(dataclasses.replace(scn, lead_out_lanes=4))
