"""The independent reader lxd-io reads our hand-made recordings: the layout we read is the real one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from _data_recordings import circling_round, straight_highd, straight_round, write_highd, write_round

from mtpgo.data.readers import read_recordings

lxd_io = pytest.importorskip("lxd_io")


def test_lxd_io_reads_highd(tmp_path: Path) -> None:
    root = tmp_path / "highd-dataset-v1.0"
    tracks = [
        straight_highd(1, 1, 30, 300.0, 13.0, -30.0, 0.5),
        straight_highd(2, 5, 30, 10.0, 27.0, 25.0, cls="Truck"),
    ]
    write_highd(root / "data", 1, tracks)
    dataset = lxd_io.Dataset(root)
    assert dataset.recording_ids == [1]
    rec = dataset.get_recording(1)
    assert rec.track_ids == [1, 2]
    ours = next(read_recordings(root, "highd"))
    for theirs_id, mine in zip(rec.track_ids, ours.tracks, strict=True):
        track = rec.get_track(theirs_id)
        local = track.get_local_trajectory()  # image-frame centre (x + width / 2, y + height / 2)
        np.testing.assert_allclose(local[:, 0], mine.states[:, 0])
        np.testing.assert_allclose(local[:, 1], -mine.states[:, 1])
        np.testing.assert_allclose(track.get_data("xVelocity"), mine.states[:, 2])
        assert track.get_meta_data("width") == mine.length and track.get_meta_data("height") == mine.width
        assert track.get_meta_data("drivingDirection") == mine.driving_direction
        assert track.get_meta_data("class").lower() == mine.agent_class
        np.testing.assert_array_equal(track.get_data("frame"), mine.frames)
    assert rec.get_meta_data("frameRate") == ours.frame_rate
    markings = [float(m) for m in rec.get_meta_data("upperLaneMarkings").split(";")]
    assert sorted(-m for m in markings) == list(ours.roads[1].lane_markings)  # type: ignore[union-attr]
    assert rec.get_track_ids_at_frame(5) == [1, 2]


def test_lxd_io_reads_round(tmp_path: Path) -> None:
    root = tmp_path / "round-dataset-v1.0"
    tracks = [
        circling_round(1, 0, 60, (10.0, -5.0), 15.0, 6.0),
        straight_round(2, 3, 40, 0.0, 0.0, 1.0, 1.0, "bicycle"),
    ]
    write_round(root / "data", 0, tracks)
    dataset = lxd_io.Dataset(root)
    rec = dataset.get_recording(0)
    ours = next(read_recordings(root, "round", centre=(10.0, -5.0)))
    for theirs_id, mine in zip(rec.track_ids, ours.tracks, strict=True):
        track = rec.get_track(theirs_id)
        np.testing.assert_allclose(track.get_local_trajectory(), mine.states[:, :2])
        np.testing.assert_allclose(
            np.deg2rad(track.get_data("heading")) % (2 * np.pi), mine.states[:, 6] % (2 * np.pi)
        )
        assert track.get_meta_data("class") == mine.agent_class
        assert track.get_meta_data("length") == mine.length
    assert rec.get_meta_data("orthoPxToMeter") == 0.1
