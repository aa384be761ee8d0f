"""Short real SUMO runs shared by the generator tests (one per scenario, once per session)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from _synth_runs import HighwayRun, RoundaboutRun

from mtpgo.data.synth.generate import synthesize
from mtpgo.data.synth.highd_writer import highd_recording, highway_geometry, write_highd
from mtpgo.data.synth.images import highway_image, roundabout_image
from mtpgo.data.synth.kinematics import to_trajectories
from mtpgo.data.synth.round_writer import round_recording, write_round
from mtpgo.data.synth.scenarios import HighwayScenario, RoundaboutScenario, get_scenario
from mtpgo.data.synth.simulate import FRAME_RATE, simulate

SEED = 20230611
# short recordings: enough traffic for the statistics, a few seconds of SUMO each
HIGHWAY_FRAMES = 40 * 25
ROUNDABOUT_FRAMES = 60 * 25
HIGHWAY = dataclasses.replace(get_scenario("highway"), warmup=30.0)
ROUNDABOUT = dataclasses.replace(get_scenario("roundabout"), warmup=40.0)
assert isinstance(HIGHWAY, HighwayScenario) and isinstance(ROUNDABOUT, RoundaboutScenario)


@pytest.fixture(scope="session")
def highway_run(tmp_path_factory: pytest.TempPathFactory) -> HighwayRun:
    # the folder name tells lxd-io which dataset (and so which image scale) it reads
    root = tmp_path_factory.mktemp("hw") / "highD-dataset-v1.0"
    sim = simulate(HIGHWAY, HIGHWAY_FRAMES + 1, SEED)
    traj = to_trajectories(sim.fcd, sim.types, 1.0 / FRAME_RATE)
    labels = {d.sumo_id: d.cls.label for d in sim.types}
    rec = highd_recording(traj, labels, HIGHWAY, 1, HIGHWAY_FRAMES, np.random.default_rng(SEED))
    write_highd(rec, root / "data", 1)
    highway_image(highway_geometry(HIGHWAY)).save(root / "data" / "01_highway.png")
    return HighwayRun(HIGHWAY, sim, traj, rec, root)


@pytest.fixture(scope="session")
def roundabout_run(tmp_path_factory: pytest.TempPathFactory) -> RoundaboutRun:
    root = tmp_path_factory.mktemp("rb") / "rounD-dataset-v1.0"
    sim = simulate(ROUNDABOUT, ROUNDABOUT_FRAMES + 1, SEED)
    traj = to_trajectories(sim.fcd, sim.types, 1.0 / FRAME_RATE)
    labels = {d.sumo_id: d.cls.label for d in sim.types}
    rec = round_recording(traj, labels, ROUNDABOUT, 0, ROUNDABOUT_FRAMES + 1, np.random.default_rng(SEED))
    write_round(rec, root / "data", 0)
    roundabout_image(sim.net_file, ROUNDABOUT).save(root / "data" / "00_background.png")
    return RoundaboutRun(ROUNDABOUT, sim, traj, rec, root)


@pytest.fixture(scope="session")
def synth_dirs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """``synthesize`` output of both scenarios: two short recordings each, on two worker processes."""
    out = {}
    for name, scn in (("highway", HIGHWAY), ("roundabout", ROUNDABOUT)):
        out[name] = tmp_path_factory.mktemp(name)
        synthesize(dataclasses.replace(scn, warmup=20.0), 0.5, SEED, out[name], recordings=2, workers=2)
    return out
