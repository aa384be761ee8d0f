"""The generated recordings are real highD/rounD files: lxd-io (an independent reader) reads them and
returns what the generator computed, and so does our own reader."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from _synth_runs import HighwayRun, RoundaboutRun

from mtpgo.data.readers import read_recordings
from mtpgo.data.synth.highd_writer import (
    HIGHD_RECORDING_META_COLUMNS,
    HIGHD_TRACKS_COLUMNS,
    HIGHD_TRACKS_META_COLUMNS,
    highway_geometry,
)
from mtpgo.data.synth.images import HIGHD_METERS_PER_PIXEL
from mtpgo.data.synth.round_writer import (
    ROUND_RECORDING_META_COLUMNS,
    ROUND_TRACKS_COLUMNS,
    ROUND_TRACKS_META_COLUMNS,
)

lxd_io = pytest.importorskip("lxd_io")

# files hold 3 (highD) or 5 (rounD) decimals
HIGHD_TOL = 1.5e-3
ROUND_TOL = 1.5e-5


def _world(traj: pd.DataFrame, frames: np.ndarray, x: float, y: float) -> pd.DataFrame:
    """The generator's world-frame rows of the one vehicle at (x, y) in ``frames[0]``, over ``frames``."""
    start = traj[(traj["frame"] == frames[0]) & (np.hypot(traj["x"] - x, traj["y"] - y) < 1e-2)]
    assert len(start) == 1, "exactly one simulated vehicle behind each written track"
    return traj[(traj["vehicle"] == start["vehicle"].iloc[0]) & traj["frame"].isin(frames)]


@pytest.mark.parametrize(
    ("suffix", "columns"),
    [
        ("tracks", HIGHD_TRACKS_COLUMNS),
        ("tracksMeta", HIGHD_TRACKS_META_COLUMNS),
        ("recordingMeta", HIGHD_RECORDING_META_COLUMNS),
    ],
)
def test_highd_headers(highway_run: HighwayRun, suffix: str, columns: tuple[str, ...]) -> None:
    header = (highway_run.root / "data" / f"01_{suffix}.csv").read_text().splitlines()[0]
    assert header.split(",") == list(columns)


@pytest.mark.parametrize(
    ("suffix", "columns"),
    [
        ("tracks", ROUND_TRACKS_COLUMNS),
        ("tracksMeta", ROUND_TRACKS_META_COLUMNS),
        ("recordingMeta", ROUND_RECORDING_META_COLUMNS),
    ],
)
def test_round_headers(roundabout_run: RoundaboutRun, suffix: str, columns: tuple[str, ...]) -> None:
    header = (roundabout_run.root / "data" / f"00_{suffix}.csv").read_text().splitlines()[0]
    assert header.split(",") == list(columns)


def test_lxd_io_reads_highd_as_generated(highway_run: HighwayRun) -> None:
    run, geo = highway_run, highway_geometry(highway_run.scn)
    dataset = lxd_io.Dataset(run.root)
    assert dataset.recording_ids == [1]
    rec = dataset.get_recording(1)
    meta = run.rec.tracks_meta
    assert rec.track_ids == meta["id"].tolist()
    assert rec.get_meta_data("frameRate") == 25
    assert rec.frames == list(range(1, 40 * 25 + 1))
    for key, marks in (("upperLaneMarkings", geo.upper_markings), ("lowerLaneMarkings", geo.lower_markings)):
        np.testing.assert_allclose([float(v) for v in rec.get_meta_data(key).split(";")], marks, atol=1e-3)
    assert rec.get_meta_data("numVehicles") == len(meta)
    assert rec.get_meta_data("numCars") + rec.get_meta_data("numTrucks") == len(meta)
    labels = {d.sumo_id: d.cls.label for d in run.sim.types}
    for track_id in rec.track_ids[:: max(1, len(rec.track_ids) // 25)]:
        track = rec.get_track(track_id)
        rows = run.rec.tracks[run.rec.tracks["id"] == track_id]
        # back to the generator's world frame: image x = world x, image y = y_top - world y
        local = track.get_local_trajectory()
        w = _world(run.traj, track.get_data("frame") - 1, local[0, 0], geo.y_top - local[0, 1])
        np.testing.assert_allclose(local[:, 0], w["x"], atol=HIGHD_TOL)
        np.testing.assert_allclose(local[:, 1], geo.y_top - w["y"].to_numpy(), atol=HIGHD_TOL)
        np.testing.assert_allclose(track.get_data("xVelocity"), w["vx"], atol=HIGHD_TOL)
        np.testing.assert_allclose(track.get_data("yVelocity"), -w["vy"].to_numpy(), atol=HIGHD_TOL)
        np.testing.assert_allclose(track.get_data("xAcceleration"), w["ax"], atol=HIGHD_TOL)
        np.testing.assert_allclose(track.get_data("laneId"), rows["laneId"])
        assert track.get_meta_data("width") == pytest.approx(w["length"].iloc[0], abs=HIGHD_TOL)
        assert track.get_meta_data("height") == pytest.approx(w["width"].iloc[0], abs=HIGHD_TOL)
        assert track.get_meta_data("class") == labels[w["vtype"].iloc[0]]
        assert track.get_meta_data("drivingDirection") == (1 if w["y"].iloc[0] > 0 else 2)
        assert np.all(np.sign(track.get_data("xVelocity")) == (-1 if w["y"].iloc[0] > 0 else 1))
    image = rec.get_background_image()
    assert image.shape[:2] == (
        round(geo.height / HIGHD_METERS_PER_PIXEL),
        round(geo.length / HIGHD_METERS_PER_PIXEL),
    )


def test_lxd_io_reads_round_as_generated(roundabout_run: RoundaboutRun) -> None:
    run = roundabout_run
    h = run.scn.half_extent
    dataset = lxd_io.Dataset(run.root)
    rec = dataset.get_recording(0)
    meta = run.rec.tracks_meta
    assert rec.track_ids == meta["trackId"].tolist() == list(range(len(meta)))
    assert rec.get_meta_data("frameRate") == 25
    assert rec.frames == list(range(0, 60 * 25 + 1))
    assert rec.get_meta_data("orthoPxToMeter") == run.scn.ortho_px_to_meter
    assert rec.get_meta_data("numTracks") == len(meta)
    labels = {d.sumo_id: d.cls.label for d in run.sim.types}
    image = rec.get_background_image()
    written = run.rec.tracks
    for track_id in rec.track_ids[:: max(1, len(rec.track_ids) // 25)]:
        track = rec.get_track(track_id)
        local = track.get_local_trajectory()
        frames = track.get_data("frame")
        w = _world(run.traj, frames, local[0, 0] - h, local[0, 1] + h)
        np.testing.assert_allclose(local[:, 0], w["x"].to_numpy() + h, atol=ROUND_TOL)
        np.testing.assert_allclose(local[:, 1], w["y"].to_numpy() - h, atol=ROUND_TOL)
        d_heading = np.deg2rad(track.get_data("heading")) - w["psi"].to_numpy()
        np.testing.assert_allclose(np.angle(np.exp(1j * d_heading)), 0.0, atol=1e-6)
        np.testing.assert_allclose(track.get_data("xVelocity"), w["vx"], atol=ROUND_TOL)
        np.testing.assert_allclose(track.get_data("yAcceleration"), w["ay"], atol=ROUND_TOL)
        speed = np.hypot(track.get_data("lonVelocity"), track.get_data("latVelocity"))
        np.testing.assert_allclose(speed, np.hypot(w["vx"], w["vy"]), atol=1e-4)
        np.testing.assert_array_equal(track.get_data("trackLifetime"), frames - frames[0])
        assert track.get_meta_data("class") == labels[w["vtype"].iloc[0]]
        assert track.get_meta_data("length") == pytest.approx(w["length"].iloc[0], abs=ROUND_TOL)
        # the trajectory lies on the drawn background, at the dataset's image scale
        px = track.get_background_image_trajectory(run.scn.ortho_px_to_meter, run.scn.image_scale)
        assert np.all((px >= -0.5) & (px <= np.array(image.shape[1::-1]) + 0.5))
        assert written[written["trackId"] == track_id]["frame"].is_monotonic_increasing


def test_round_background_shows_the_road_under_the_vehicles(roundabout_run: RoundaboutRun) -> None:
    """Vehicle centres fall on asphalt (grey) pixels of the background, not on grass."""
    run = roundabout_run
    image = lxd_io.Dataset(run.root).get_recording(0).get_background_image()
    t = run.rec.tracks
    mpp = run.scn.ortho_px_to_meter * run.scn.image_scale
    u = np.clip((t["xCenter"] / mpp).astype(int), 0, image.shape[1] - 1)
    v = np.clip((-t["yCenter"] / mpp).astype(int), 0, image.shape[0] - 1)
    rgb = image[v, u, :3].astype(float)
    grey = np.abs(rgb[:, 0] - rgb[:, 1]) < 0.05 * rgb.max()
    assert grey.mean() > 0.99


def test_our_reader_reads_synthesize_output(synth_dirs: dict[str, Path]) -> None:
    hd = list(read_recordings(synth_dirs["highway"], "highd"))
    rd = list(read_recordings(synth_dirs["roundabout"], "round"))
    assert [r.recording_id for r in hd] == [1, 2] and [r.recording_id for r in rd] == [0, 1]
    assert all(r.frame_rate == 25 and r.background is not None for r in hd + rd)
    locations = json.loads((synth_dirs["roundabout"] / "data" / "locations.json").read_text())
    manifest = json.loads((synth_dirs["roundabout"] / "synth.json").read_text())
    h = manifest["parameters"]["diameter"] / 2.0 + manifest["parameters"]["visible_arm"]
    assert locations["0"]["centre"] == [h, -h]
    seeds = [r["seed"] for r in manifest["recordings"]]
    assert len(set(seeds)) == 2
    # the centre the reader uses is the written one (no estimate needed)
    for r in rd:
        assert r.roads[0].centre == (h, -h)  # type: ignore[union-attr]
