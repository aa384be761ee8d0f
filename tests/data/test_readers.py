"""Readers: highD image frame -> world frame, rounD as is, file discovery, roundabout centre sources."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
from _data_recordings import circling_round, straight_highd, straight_round, write_highd, write_round

from mtpgo.data.errors import DataFormatError
from mtpgo.data.features import HighwayRoad, RoundaboutRoad
from mtpgo.data.readers import find_recordings, read_recording, read_recordings


def test_highd_is_converted_to_the_world_frame(tmp_path: Path) -> None:
    tracks = [
        straight_highd(1, 1, 30, 300.0, 13.0, -30.0, 0.5, length=4.2, width=1.9),  # upper road, moving -x
        straight_highd(2, 5, 30, 10.0, 27.0, 25.0, -1.0, length=12.0, width=2.5, cls="Truck"),
    ]
    write_highd(tmp_path / "data", 7, tracks)
    [rec] = read_recordings(tmp_path, "highd")  # recordings found in DIR/data
    assert rec.recording_id == 7 and rec.frame_rate == 25.0 and rec.location_id == 1
    assert rec.background is not None and rec.background.name == "07_highway.png"
    up, low = rec.tracks
    assert (up.track_id, up.driving_direction, up.agent_class) == (1, 1, "car")
    assert (low.track_id, low.driving_direction, low.agent_class) == (2, 2, "truck")
    assert (up.length, up.width) == (4.2, 1.9) and (low.length, low.width) == (12.0, 2.5)
    np.testing.assert_array_equal(up.frames, np.arange(1, 31))
    # centre of the box, y flipped; velocity y flipped; heading from velocity
    np.testing.assert_allclose(up.states[0, :4], [300.0, -13.0, -30.0, -0.5], atol=1e-9)
    assert up.states[0, 6] == pytest.approx(np.arctan2(-0.5, -30.0))
    np.testing.assert_allclose(low.states[3, :4], [10.0 + 25.0 * 3 / 25, -(27.0 - 3 / 25), 25.0, 1.0])
    assert low.states[0, 6] == pytest.approx(np.arctan2(1.0, 25.0))
    assert rec.roads[1] == HighwayRoad([-8.0, -11.5, -15.0, -18.5], 1)
    assert rec.roads[2] == HighwayRoad([-22.0, -25.5, -29.0, -32.5], 2)
    assert rec.road_for(up) is rec.roads[1]


def test_highd_heading_falls_back_to_driving_direction_when_standing(tmp_path: Path) -> None:
    write_highd(tmp_path, 1, [straight_highd(1, 1, 5, 300.0, 13.0, 0.0, direction=1)])
    [rec] = read_recordings(tmp_path, "highd")
    np.testing.assert_allclose(rec.tracks[0].states[:, 6], np.pi)


def test_round_heading_degrees_to_radians_and_classes(tmp_path: Path) -> None:
    tracks = [
        straight_round(3, 0, 10, 5.0, 6.0, 0.0, -2.0),
        straight_round(4, 0, 10, 0.0, 0.0, 1.0, 0.0, "pedestrian"),
    ]
    tracks[0].heading[:] = 270.0
    write_round(tmp_path, 2, tracks)
    [rec] = read_recordings(tmp_path, "round", centre=(1.0, 2.0))
    t = rec.tracks[0]
    np.testing.assert_allclose(t.states[0], [5.0, 6.0, 0.0, -2.0, 0.0, 0.0, -np.pi / 2], atol=1e-12)
    assert rec.tracks[1].agent_class == "pedestrian" and rec.tracks[1].driving_direction == 0
    assert list(rec.roads) == [0] and rec.roads[0].centre == (1.0, 2.0)  # type: ignore[union-attr]


def _circling(n_cars: int = 8) -> list:
    return [circling_round(i, 10 * i, 150, (40.0, -25.0), 15.0, 7.0, phase=0.7 * i) for i in range(n_cars)]


def test_round_centre_is_estimated_from_circling_traffic(tmp_path: Path) -> None:
    tracks = [*_circling(), straight_round(100, 0, 200, -20.0, -25.0, 8.0, 0.0)]  # plus an arm, straight
    write_round(tmp_path, 1, tracks)
    [rec] = read_recordings(tmp_path, "round")
    road = rec.roads[0]
    assert isinstance(road, RoundaboutRoad)
    np.testing.assert_allclose(road.centre, (40.0, -25.0), atol=0.2)
    assert road.ring_radius == pytest.approx(15.0, abs=0.3)  # the circling cars' radius


def test_round_centre_from_locations_json(tmp_path: Path) -> None:
    write_round(tmp_path, 1, [straight_round(1, 0, 10, 0.0, 0.0, 3.0, 0.0)], location_id=4)
    (tmp_path / "locations.json").write_text(json.dumps({"4": {"centre": [12.5, -3.0]}}))
    [rec] = read_recordings(tmp_path, "round")
    assert rec.roads[0] == RoundaboutRoad((12.5, -3.0), 16.6, 21.4)  # no ring given, none circles
    [rec] = read_recordings(tmp_path, "round", centre=(1.0, 1.0))  # the argument wins
    assert rec.roads[0].centre == (1.0, 1.0)  # type: ignore[union-attr]


def test_round_ring_from_locations_json(tmp_path: Path) -> None:
    write_round(tmp_path, 1, [straight_round(1, 0, 10, 0.0, 0.0, 3.0, 0.0)], location_id=4)
    entry = {"centre": [12.5, -3.0], "innerRadius": 10.0, "outerRadius": 14.5}
    (tmp_path / "locations.json").write_text(json.dumps({"4": entry}))
    [rec] = read_recordings(tmp_path, "round")
    assert rec.roads[0] == RoundaboutRoad((12.5, -3.0), 10.0, 14.5)
    (tmp_path / "locations.json").write_text(json.dumps({"4": entry | {"innerRadius": 20.0}}))
    with pytest.raises(DataFormatError, match="inner < outer"):
        list(read_recordings(tmp_path, "round"))


def test_round_centre_not_estimable_says_what_to_do(tmp_path: Path) -> None:
    write_round(tmp_path, 1, [straight_round(1, 0, 100, 0.0, 0.0, 3.0, 0.0)])
    with pytest.raises(
        DataFormatError, match=r"01_tracks.csv: cannot estimate the roundabout centre.*--centre X,Y"
    ):
        list(read_recordings(tmp_path, "round"))


def test_recordings_are_found_in_order_and_background_is_optional(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    for rec_id in (10, 2):
        write_highd(tmp_path, rec_id, [straight_highd(1, 1, 5, 10.0, 27.0, 25.0)], image=rec_id != 10)
    with caplog.at_level(logging.WARNING):
        found = find_recordings(tmp_path, "highd")
    assert [f.prefix for f in found] == ["02", "10"]
    assert found[1].background is None and "no background image" in caplog.text
    rec = read_recording(found[0], "highd")
    assert rec.files == (found[0].tracks, found[0].tracks_meta, found[0].recording_meta)


def test_find_recordings_errors(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError, match="no recordings"):
        find_recordings(tmp_path, "highd")
    with pytest.raises(DataFormatError, match="not a directory"):
        find_recordings(tmp_path / "missing", "highd")
    with pytest.raises(ValueError, match="unknown dataset 'ind'; valid: highd, round"):
        find_recordings(tmp_path, "ind")
