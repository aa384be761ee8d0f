"""Sanity statistics: box geometry and recording_stats on recordings with known answers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from _data_recordings import circling_round, straight_highd, straight_round, write_highd, write_round

from mtpgo.data.readers import read_recordings
from mtpgo.data.report import box_corners, box_distance, format_stats, recording_stats


def _box(x: float, y: float, psi: float = 0.0, length: float = 4.0, width: float = 2.0) -> np.ndarray:
    return box_corners(np.array([x, y]), np.array(psi), np.array(length), np.array(width))


def test_box_corners_counter_clockwise() -> None:
    np.testing.assert_allclose(_box(0.0, 0.0), [[2, 1], [-2, 1], [-2, -1], [2, -1]])
    np.testing.assert_allclose(_box(1.0, 0.0, np.pi / 2), [[0, 2], [0, -2], [2, -2], [2, 2]], atol=1e-12)


@pytest.mark.parametrize(
    ("b", "distance", "overlap"),
    [
        (_box(5.0, 0.0), 1.0, False),  # bumper to bumper, 1 m
        (_box(0.0, 3.0), 1.0, False),  # side by side, 1 m
        (_box(3.0, 0.0), 0.0, True),  # 1 m overlap
        (_box(0.0, 0.0, 0.3), 0.0, True),  # same place, rotated
        (_box(7.0, 5.0), np.hypot(3.0, 3.0), False),  # corner to corner
        (_box(2.0 + np.sqrt(2) + 0.5, 0.0, np.pi / 4, 2.0, 2.0), 0.5, False),  # diamond tip to the face x = 2
    ],
)
def test_box_distance(b: np.ndarray, distance: float, overlap: bool) -> None:
    d, o = box_distance(_box(0.0, 0.0)[None], b[None])
    assert d[0] == pytest.approx(distance) and bool(o[0]) is overlap


def test_highway_stats_known_values(tmp_path: Path) -> None:
    n = 100
    a = straight_highd(1, 1, n, 10.0, 27.0, 25.0, 0.8)  # lateral 0.8 m/s
    a.ax = np.full(n, 2.0)
    a.ay = np.full(n, -1.5)  # |a| = 2.5
    b = straight_highd(2, 1, n, 17.0, 27.0, 25.0, 0.8)  # 7 m ahead of a: 2.5 m gap
    c = straight_highd(3, 1, n, 12.0, 27.5, 25.0, 0.8)  # overlaps a, 0.5 m behind b
    c.xc = c.xc.copy()
    c.xc[50:] += 30.0  # a 30 m teleport at frame 51, away from everyone
    write_highd(tmp_path, 1, [a, b, c])
    [rec] = read_recordings(tmp_path, "highd")
    stats = recording_stats(rec)
    assert stats.tracks == stats.vehicles == 3 and stats.rows == 3 * n
    assert stats.duration_s == pytest.approx((n - 1) / 25)
    assert stats.accel_max == pytest.approx(2.5) and stats.accel_frac_above_3 == 0.0
    assert stats.lat_speed_max == pytest.approx(0.8)
    assert stats.yaw_rate_max == pytest.approx(0.0, abs=1e-9)
    assert stats.max_jump_m == pytest.approx(np.hypot(30.0 + 1.0, 0.8 / 25), rel=1e-6)
    assert stats.min_gap_m == 0.0
    assert stats.overlaps == 50  # c overlaps a for the first 50 frames
    assert stats.as_dict()["overlaps"] == 50
    assert "overlaps 50" in format_stats(stats)
    every_5 = recording_stats(rec, frame_step=5)
    assert every_5.overlaps == 10


def test_gap_without_overlap(tmp_path: Path) -> None:
    write_highd(
        tmp_path, 1, [straight_highd(1, 1, 20, 10.0, 27.0, 25.0), straight_highd(2, 1, 20, 16.5, 27.0, 25.0)]
    )
    [rec] = read_recordings(tmp_path, "highd")
    stats = recording_stats(rec)
    assert stats.min_gap_m == pytest.approx(2.0) and stats.overlaps == 0
    assert stats.pos_vel_mismatch_p99 == pytest.approx(0.0, abs=1e-6)


def test_roundabout_yaw_rate_and_vulnerable_users_left_out(tmp_path: Path) -> None:
    # a car circling at 6 m/s on a 12 m radius: yaw rate 0.5 rad/s, centripetal 3 m/s^2, no lateral slip
    car = circling_round(1, 0, 200, (0.0, 0.0), 12.0, 6.0)
    walkers = [
        straight_round(2, 0, 200, 12.0, 0.0, 0.0, 1.0, "pedestrian"),
        straight_round(3, 0, 200, 12.3, 0.2, 0.0, 1.0, "pedestrian"),
    ]
    write_round(tmp_path, 1, [car, *walkers])
    [rec] = read_recordings(tmp_path, "round", centre=(0.0, 0.0))
    stats = recording_stats(rec)
    assert stats.vehicles == 1
    assert stats.yaw_rate_p99 == pytest.approx(0.5, rel=1e-3) and stats.yaw_rate_max == pytest.approx(
        0.5, rel=1e-3
    )
    assert stats.accel_p50 == pytest.approx(3.0)
    assert stats.lat_speed_max == pytest.approx(0.0, abs=1e-5)
    assert stats.min_gap_m is None and stats.overlaps == 0  # pedestrians overlap, but are not checked
    assert stats.pos_vel_mismatch_p99 < 0.02  # chord vs tangent on a circle


def test_frame_step_validation(tmp_path: Path) -> None:
    write_round(tmp_path, 1, [straight_round(1, 0, 20, 0.0, 0.0, 3.0, 0.0)])
    [rec] = read_recordings(tmp_path, "round", centre=(0.0, 0.0))
    with pytest.raises(ValueError, match="frame_step must be >= 1, got 0"):
        recording_stats(rec, frame_step=0)
