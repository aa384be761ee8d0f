"""build_scene: the mtpgo.scene layout, the highway flip in both directions, masks, SceneFrame."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mtpgo.collate import collate_batch
from mtpgo.data.features import HighwayRoad, RoundaboutRoad, lane_deviation
from mtpgo.data.scenes import AgentHistory, SceneFrame, build_scene, class_index
from mtpgo.scene import AGENT_CLASSES, DATASETS, DT, FEATURE_DIM, HISTORY_STEPS, HORIZON_STEPS

UPPER = HighwayRoad([-8.0, -11.5, -15.0, -18.5], 1)
LOWER = HighwayRoad([-22.0, -25.5, -29.0, -32.5], 2)
ROAD = {"highd": LOWER, "round": RoundaboutRoad((0.0, 0.0))}


def moving(
    x0: float, y0: float, vx: float, vy: float, steps: int, tid: int, future: bool = True
) -> AgentHistory:
    """Constant velocity agent whose last history row is at (x0, y0); heading along the velocity."""
    t = np.arange(-steps + 1, 1) * DT
    tf = np.arange(1, HORIZON_STEPS + 1) * DT
    psi = np.arctan2(vy, vx)

    def rows(tt: np.ndarray) -> np.ndarray:
        out = np.zeros((len(tt), 7))
        out[:, 0], out[:, 1], out[:, 2], out[:, 3], out[:, 6] = x0 + vx * tt, y0 + vy * tt, vx, vy, psi
        return out

    return AgentHistory(
        rows(t), np.ones(steps, bool), 4.5, 1.8, "car", tid, future=rows(tf) if future else None
    )


@pytest.mark.parametrize("dataset", DATASETS)
def test_layout_matches_the_contract(dataset: str) -> None:
    steps = HISTORY_STEPS[dataset]
    agents = [moving(100.0, -23.75, 30.0, 0.0, steps, 7), moving(80.0, -27.25, 25.0, 0.0, steps, 9)]
    data, _ = build_scene(agents, ROAD[dataset], dataset, target=1, recording_id=3, frame=126)
    n = 2
    expected = {
        "x": ((n, steps, FEATURE_DIM), torch.float32),
        "hist_mask": ((n, steps), torch.bool),
        "y": ((n, HORIZON_STEPS, 7), torch.float32),
        "fut_mask": ((n, HORIZON_STEPS), torch.bool),
        "is_target": ((n,), torch.bool),
        "length": ((n,), torch.float32),
        "width": ((n,), torch.float32),
        "agent_class": ((n,), torch.int64),
        "track_id": ((n,), torch.int64),
        "origin": ((1, 2), torch.float64),
        "flip": ((1,), torch.bool),
        "recording_id": ((1,), torch.int64),
        "frame": ((1,), torch.int64),
    }
    for key, (shape, dtype) in expected.items():
        assert tuple(data[key].shape) == shape, key
        assert data[key].dtype == dtype, key
    assert data.num_nodes == n
    assert data.is_target.tolist() == [False, True]
    assert data.track_id.tolist() == [7, 9]
    assert data.origin.tolist() == [[80.0, -27.25]]
    assert int(data.recording_id) == 3 and int(data.frame) == 126
    torch.testing.assert_close(data.x[1, -1, :2], torch.zeros(2))
    assert bool(data.hist_mask[:, -1].all())


def test_highway_direction_2_is_not_flipped() -> None:
    agents = [moving(100.0, -23.75, 30.0, 1.0, 10, 1), moving(120.0, -27.25, 28.0, 0.0, 10, 2)]
    data, frame = build_scene(agents, LOWER, "highd")
    assert not frame.flip and not bool(data.flip)
    x = data.x[:, -1]
    torch.testing.assert_close(x[1, :2], torch.tensor([20.0, -3.5]))  # ahead, to the right (world -y)
    torch.testing.assert_close(x[0, 2:4], torch.tensor([30.0, 1.0]))
    assert x[0, 6].item() == pytest.approx(np.arctan2(1.0, 30.0))
    assert x[1, 7].item() == pytest.approx(0.0)  # centre of the middle lane
    assert x[0, 7].item() == pytest.approx(0.0)


def test_highway_direction_1_is_rotated_so_travel_is_plus_x_and_left_is_plus_y() -> None:
    # target on the upper road moving -x; the neighbour is 20 m ahead (smaller world x) and one lane to
    # the left (towards the median = world -y).
    agents = [moving(100.0, -9.75, -30.0, -1.0, 10, 1), moving(80.0, -13.25, -28.0, 0.0, 10, 2)]
    data, frame = build_scene(agents, UPPER, "highd")
    assert frame.flip and bool(data.flip)
    x = data.x[:, -1]
    torch.testing.assert_close(x[1, :2], torch.tensor([20.0, 3.5]))  # ahead and left
    torch.testing.assert_close(x[0, 2:4], torch.tensor([30.0, 1.0]))  # travel +x, drifting left
    assert x[0, 6].item() == pytest.approx(np.arctan2(1.0, 30.0), abs=1e-6)
    # the past lies behind the target (negative scene x)
    assert data.x[0, 0, 0].item() == pytest.approx(-30.0 * 9 * DT, rel=1e-5)
    # futures are in the same frame
    assert data.y[0, -1, 0].item() == pytest.approx(30.0 * HORIZON_STEPS * DT, rel=1e-5)
    # drifting towards world -y (left of travel) makes d_y grow: road features agree with the scene y sign
    assert data.x[0, -1, 7].item() == pytest.approx(float(lane_deviation(-9.75, UPPER)))
    assert data.x[0, 0, 7].item() < data.x[0, -1, 7].item()


def test_masks_absent_history_and_missing_future() -> None:
    full = moving(0.0, 0.0, 5.0, 0.0, 15, 1)
    short = moving(10.0, 0.0, 5.0, 0.0, 4, 2, future=False)  # 4 history rows, no future
    gappy = moving(-10.0, 0.0, 5.0, 0.0, 15, 3)
    present = gappy.present.copy()
    present[[0, 5]] = False
    gappy = AgentHistory(gappy.states, present, 4.0, 1.7, "bicycle", 3, gappy.future, np.arange(25) < 10)
    data, _ = build_scene([full, short, gappy], RoundaboutRoad((0.0, -30.0)), "round")
    assert data.hist_mask[0].all()
    assert data.hist_mask[1].tolist() == [False] * 11 + [True] * 4
    assert not data.x[1, :11].any()
    assert data.x[1, 11:, 7].gt(0).all()  # r > 0 where present
    assert not data.hist_mask[2, 0] and not data.hist_mask[2, 5] and data.hist_mask[2, 1]
    assert not data.x[2, 5].any()
    assert not data.fut_mask[1].any() and not data.y[1].any()
    assert data.fut_mask[2].tolist() == [True] * 10 + [False] * 15
    assert not data.y[2, 10:].any() and data.y[2, :10, 2].eq(5.0).all()
    assert data.agent_class.tolist() == [0, 0, AGENT_CLASSES.index("bicycle")]


def test_longer_history_keeps_the_last_rows() -> None:
    agent = moving(0.0, -23.75, 30.0, 0.0, 25, 1)
    data, _ = build_scene([agent], LOWER, "highd")
    assert data.hist_mask.all()
    assert data.x[0, 0, 0].item() == pytest.approx(-30.0 * 9 * DT, rel=1e-5)


@pytest.mark.parametrize("dataset", DATASETS)
def test_a_model_reading_fewer_steps_gets_the_last_rows_of_the_full_scene(dataset: str) -> None:
    steps = HISTORY_STEPS[dataset]
    agents = [moving(100.0, -23.75, 30.0, 0.0, steps, 7), moving(80.0, -27.25, 25.0, 1.0, 3, 9)]
    full, _ = build_scene(agents, ROAD[dataset], dataset)
    short, _ = build_scene(agents, ROAD[dataset], dataset, history_steps=4)
    assert short.x.shape[1] == 4 and torch.equal(short.x, full.x[:, -4:])
    assert torch.equal(short.hist_mask, full.hist_mask[:, -4:]) and short.hist_mask[1].tolist() == [
        False,
        True,
        True,
        True,
    ]
    assert torch.equal(short.y, full.y)
    with pytest.raises(ValueError, match="history_steps must be positive"):
        build_scene(agents, ROAD[dataset], dataset, history_steps=0)


def test_scene_frame_round_trips_numpy_and_torch() -> None:
    frame = SceneFrame(origin=(100.0, -10.0), flip=True)
    world = np.array([[90.0, -12.0], [130.0, -5.0]])
    np.testing.assert_allclose(frame.to_scene(world), [[10.0, 2.0], [-30.0, -5.0]])
    np.testing.assert_allclose(frame.to_world(frame.to_scene(world)), world)
    t = torch.tensor([[10.0, 2.0]], dtype=torch.float64)
    torch.testing.assert_close(frame.to_world(t), torch.tensor([[90.0, -12.0]], dtype=torch.float64))
    cov = torch.tensor([[[2.0, 0.5], [0.5, 1.0]]])
    torch.testing.assert_close(frame.cov_to_world(cov), cov)
    torch.testing.assert_close(frame.vec_to_world(torch.tensor([3.0, 1.0])), torch.tensor([-3.0, -1.0]))
    assert float(frame.angle_to_world(torch.tensor(0.0))) == pytest.approx(np.pi)
    assert float(frame.angle_to_world(np.array(0.5))) == pytest.approx(0.5 - np.pi)
    assert SceneFrame((0.0, 0.0), False).to_world(t) is not None


def test_scene_frame_from_batch_maps_predictions_back() -> None:
    a, fa = build_scene([moving(100.0, -9.75, -30.0, 0.0, 10, 1)], UPPER, "highd")
    b, fb = build_scene([moving(50.0, -23.75, 30.0, 0.0, 10, 2)], LOWER, "highd")
    batch = collate_batch([a, b])
    assert SceneFrame.from_data(batch, 0) == fa and SceneFrame.from_data(batch, 1) == fb
    future_world = fa.to_world(batch.y[0, :, :2].double())
    expected_x = 100.0 - 30.0 * DT * np.arange(1, HORIZON_STEPS + 1)
    np.testing.assert_allclose(future_world[:, 0].numpy(), expected_x, rtol=1e-6)
    np.testing.assert_allclose(future_world[:, 1].numpy(), -9.75, rtol=1e-6)


def test_errors_name_the_problem() -> None:
    good = moving(0.0, -23.75, 30.0, 0.0, 10, 1)
    absent = AgentHistory(good.states, np.arange(10) < 5, 4.5, 1.8, "car", 5)
    with pytest.raises(ValueError, match=r"agent 1 \(track 5\) is not present"):
        build_scene([good, absent], LOWER, "highd")
    with pytest.raises(ValueError, match="needs a HighwayRoad"):
        build_scene([good], RoundaboutRoad((0.0, 0.0)), "highd")
    with pytest.raises(ValueError, match="unknown dataset 'ind'; valid: highd, round"):
        build_scene([good], LOWER, "ind")
    with pytest.raises(ValueError, match="target index 2 out of range"):
        build_scene([good], LOWER, "highd", target=2)
    with pytest.raises(ValueError, match=r"shape \(T, 7\)"):
        build_scene([AgentHistory(np.zeros((10, 6)), np.ones(10, bool), 4.5, 1.8, 0, 1)], LOWER, "highd")
    bad = good.states.copy()
    bad[3, 2] = np.nan
    with pytest.raises(ValueError, match="agent 1 states has non-finite values"):
        build_scene([good, AgentHistory(bad, good.present, 4.5, 1.8, 0, 2)], LOWER, "highd")
    masked = good.present.copy()
    masked[3] = False  # a non-finite value at an absent step is ignored
    data, _ = build_scene([good, AgentHistory(bad, masked, 4.5, 1.8, 0, 2)], LOWER, "highd")
    assert torch.isfinite(data.x).all()
    with pytest.raises(ValueError, match="at least one agent"):
        build_scene([], LOWER, "highd")


@pytest.mark.parametrize("name", AGENT_CLASSES)
def test_class_index_accepts_every_class(name: str) -> None:
    assert class_index(name.upper()) == AGENT_CLASSES.index(name)


def test_class_index_rejects_unknown() -> None:
    with pytest.raises(ValueError, match="unknown agent class 'tram'; valid: car, van"):
        class_index("tram")
