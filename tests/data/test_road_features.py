"""Road features of paper Table I: d_y, d_r (highway), r, theta (roundabout), with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mtpgo.data.features import (
    HighwayRoad,
    RoundaboutRoad,
    lane_deviation,
    road_deviation,
    road_features,
    roundabout_features,
    wrap_angle,
)

# Lower road of a highD-like image, converted to the world frame (y up): markings at world y -22 .. -32.5.
LOWER = HighwayRoad([-22.0, -25.5, -29.0, -32.5], 2)  # travel +x, left = +y (towards -22, the median)
UPPER = HighwayRoad([-8.0, -11.5, -15.0, -18.5], 1)  # travel -x, left = -y (towards -18.5, the median)


@pytest.mark.parametrize(
    ("y", "expected"),
    [
        (-23.75, 0.0),  # centre of the leftmost lane
        (-22.875, 0.5),  # half-way to its left marking
        (-24.625, -0.5),  # half-way to its right marking
        (-27.25, 0.0),  # centre of the middle lane
        (-32.0, -1.25 / 1.75),  # right lane (centre -30.75), 1.25 m to the right
        (-21.0, 1.0),  # beyond the outer marking: clipped
        (-40.0, -1.0),
    ],
)
def test_lane_deviation_direction_2(y: float, expected: float) -> None:
    assert lane_deviation(y, LOWER) == pytest.approx(expected)


def test_lane_deviation_direction_1_is_signed_to_the_left_of_travel() -> None:
    # lane between -8 and -11.5: centre -9.75; y = -10.625 is 0.875 m towards -y, i.e. left of travel.
    assert lane_deviation(-10.625, UPPER) == pytest.approx(0.5)
    assert lane_deviation(-8.875, UPPER) == pytest.approx(-0.5)
    # the median-side lane (-15 .. -18.5) centre
    assert lane_deviation(-16.75, UPPER) == pytest.approx(0.0)


def test_road_deviation_known_values() -> None:
    # road centre -27.25, half width 5.25
    assert road_deviation(-27.25, LOWER) == pytest.approx(0.0)
    assert road_deviation(-22.0, LOWER) == pytest.approx(1.0)  # median side = left of travel
    assert road_deviation(-32.5, LOWER) == pytest.approx(-1.0)
    assert road_deviation(-24.625, LOWER) == pytest.approx(2.625 / 5.25)
    # upper road: centre -13.25, half 5.25; -18.5 is the median side = left of travel of direction 1
    assert road_deviation(-18.5, UPPER) == pytest.approx(1.0)
    assert road_deviation(-10.625, UPPER) == pytest.approx(-2.625 / 5.25)


def test_roundabout_features_known_values() -> None:
    road = RoundaboutRoad((10.0, 5.0))
    feats = roundabout_features(np.array([[10.0, 8.0], [7.0, 5.0], [13.0, 1.0], [10.0, 5.0]]), road)
    np.testing.assert_allclose(feats[:, 0], [3.0, 3.0, 5.0, 0.0])
    np.testing.assert_allclose(feats[:, 1], [np.pi / 2, np.pi, np.arctan2(-4.0, 3.0), 0.0])


def test_road_features_dispatch_and_shapes() -> None:
    xy = np.zeros((3, 4, 2))
    xy[..., 1] = -23.75
    out = road_features(xy, LOWER)
    assert out.shape == (3, 4, 2)
    np.testing.assert_allclose(out[..., 0], 0.0)
    np.testing.assert_allclose(out[..., 1], (-23.75 + 27.25) / 5.25)
    assert road_features(xy, RoundaboutRoad((0.0, 0.0))).shape == (3, 4, 2)


def test_wrap_angle_half_open_interval() -> None:
    np.testing.assert_allclose(
        wrap_angle([-np.pi, np.pi, 3 * np.pi, 0.5, -0.5 - 2 * np.pi]), [np.pi, np.pi, np.pi, 0.5, -0.5]
    )


@given(
    y=st.floats(-100, 100),
    gaps=st.lists(st.floats(0.5, 6.0), min_size=1, max_size=5),
    start=st.floats(-50, 50),
    direction=st.sampled_from([1, 2]),
)
def test_highway_features_stay_in_unit_interval(
    y: float, gaps: list[float], start: float, direction: int
) -> None:
    road = HighwayRoad(list(start + np.concatenate([[0.0], np.cumsum(gaps)])), direction)
    assert -1.0 <= float(lane_deviation(y, road)) <= 1.0
    assert -1.0 <= float(road_deviation(y, road)) <= 1.0


def test_markings_are_sorted_and_validated() -> None:
    assert HighwayRoad([3.0, 1.0, 2.0], 2).lane_markings == (1.0, 2.0, 3.0)
    with pytest.raises(ValueError, match="at least two distinct"):
        HighwayRoad([1.0], 2)
    with pytest.raises(ValueError, match="at least two distinct"):
        HighwayRoad([1.0, 1.0], 2)
    with pytest.raises(ValueError, match="driving_direction must be 1 or 2, got 3"):
        HighwayRoad([1.0, 2.0], 3)
    with pytest.raises(ValueError, match="centre must be two finite numbers"):
        RoundaboutRoad((1.0, float("nan")))
