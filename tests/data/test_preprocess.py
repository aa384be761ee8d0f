"""Preprocessing: down-sampling indices, target and neighbour choice, windows and masks, stride."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from _data_recordings import straight_highd, straight_round, write_highd, write_round

from mtpgo.data.preprocess import PreprocessConfig, downsample, downsample_factor, recording_scenes
from mtpgo.data.readers import Recording, read_recordings
from mtpgo.scene import AGENT_CLASSES, HORIZON_STEPS, MAX_NEIGHBOURS


def _one(folder: Path, dataset: str, **kw: object) -> Recording:
    [rec] = read_recordings(folder, dataset, **kw)  # type: ignore[arg-type]
    return rec


def test_downsampling_indices_highd_frames_from_one(tmp_path: Path) -> None:
    write_highd(
        tmp_path, 1, [straight_highd(1, 1, 40, 10.0, 27.0, 25.0), straight_highd(2, 3, 20, 0.0, 30.0, 25.0)]
    )
    f0, factor, tracks = downsample(_one(tmp_path, "highd"))
    assert (f0, factor) == (1, 5)
    a, b = tracks
    assert a.start == 0 and len(a.states) == 8  # frames 1, 6, ..., 36
    np.testing.assert_allclose(a.states[:, 0], 10.0 + 25.0 * np.arange(0, 40, 5) / 25.0)
    assert b.start == 1 and len(b.states) == 4  # frames 6, 11, 16, 21 of 3..22
    np.testing.assert_allclose(b.states[0, 0], 0.0 + 25.0 * 3 / 25.0)


def test_downsampling_round_frames_from_zero_and_gaps(tmp_path: Path) -> None:
    track = straight_round(1, 0, 31, 0.0, 0.0, 5.0, 0.0)
    keep = np.ones(31, bool)
    keep[10] = False  # a missing grid frame becomes an absent step
    for name in ("frames", "x", "y", "vx", "vy", "heading"):
        setattr(track, name, getattr(track, name)[keep])
    write_round(tmp_path, 1, [track])
    f0, factor, [gt] = downsample(_one(tmp_path, "round", centre=(0.0, 0.0)))
    assert (f0, factor) == (0, 5)
    assert gt.present.tolist() == [True, True, False, True, True, True, True]


@pytest.mark.parametrize(("rate", "factor"), [(25.0, 5), (50.0, 10), (5.0, 1)])
def test_downsample_factor(rate: float, factor: int) -> None:
    assert downsample_factor(rate) == factor


def test_downsample_factor_rejects_other_rates() -> None:
    with pytest.raises(ValueError, match=r"frame rate 24.0 Hz is not a whole multiple"):
        downsample_factor(24.0)


def test_highd_neighbours_same_direction_within_300m_nearest_ten(tmp_path: Path) -> None:
    n = 200  # frames: 8 s
    target = straight_highd(1, 1, n, 400.0, 27.0, 20.0)  # lower road, moving +x
    same = [straight_highd(10 + k, 1, n, 400.0 + 20.0 * (k + 1), 30.5, 20.0) for k in range(12)]  # 20..240 m
    far = straight_highd(50, 1, n, 400.0 - 310.0, 27.0, 20.0)  # 310 m behind: out of reach
    opposite = straight_highd(60, 1, n, 402.0, 13.0, -20.0)  # 2 m away but the other direction
    write_highd(tmp_path, 1, [target, *same, far, opposite])
    scenes = recording_scenes(_one(tmp_path, "highd"), PreprocessConfig("highd", stride=1000))
    by_target = {int(s.track_id[0]): s for s in scenes}
    s = by_target[1]
    assert s.is_target.tolist() == [True] + [False] * MAX_NEIGHBOURS
    assert s.track_id.tolist() == [1, *range(10, 20)]  # nearest first, ten of twelve
    scene_x = s.x[:, -1, 0]
    assert torch.all(scene_x[1:] > 0) and torch.all(torch.diff(scene_x[1:]) > 0)
    assert 50 not in by_target[13].track_id.tolist()  # 390 m away from 13 as well
    assert by_target[60].track_id.tolist() == [60]  # alone in its direction
    assert bool(by_target[60].flip) and not bool(s.flip)
    assert int(s.frame) == 1


def test_round_neighbours_any_class_within_50m_and_vehicles_only_as_targets(tmp_path: Path) -> None:
    n = 150
    tracks = [
        straight_round(1, 0, n, 0.0, 0.0, 5.0, 0.0),
        straight_round(2, 0, n, 0.0, 30.0, 5.0, 0.0, "pedestrian"),
        straight_round(3, 0, n, 0.0, -49.0, 5.0, 0.0, "bicycle"),
        straight_round(4, 0, n, 0.0, 51.0, 5.0, 0.0, "truck"),  # 51 m from 1, 21 m from 2
    ]
    write_round(tmp_path, 1, tracks)
    scenes = recording_scenes(
        _one(tmp_path, "round", centre=(0.0, 0.0)), PreprocessConfig("round", stride=1000)
    )
    by_target = {int(s.track_id[0]): s for s in scenes}
    assert sorted(by_target) == [1, 4]  # pedestrian and bicycle are no targets
    assert by_target[1].track_id.tolist() == [1, 2, 3]
    assert by_target[4].track_id.tolist() == [4, 2]
    classes = by_target[1].agent_class.tolist()
    assert classes == [AGENT_CLASSES.index(c) for c in ("car", "pedestrian", "bicycle")]


def test_windows_masks_and_target_future_rule(tmp_path: Path) -> None:
    # target 1 lives frames 0..199; 2 arrives at frame 20 and leaves at frame 60; 3 leaves at 100.
    tracks = [
        straight_round(1, 0, 200, 0.0, 0.0, 5.0, 0.0),
        straight_round(2, 20, 41, 5.0, 0.0, 5.0, 0.0),
        straight_round(3, 0, 101, -5.0, 0.0, 5.0, 0.0),
    ]
    write_round(tmp_path, 1, tracks)
    rec = _one(tmp_path, "round", centre=(0.0, 0.0))
    scenes = recording_scenes(rec, PreprocessConfig("round", stride=5))  # every 1 s (grid 0, 5, 10, ...)
    frames = {(int(s.frame), int(s.track_id[0])) for s in scenes}
    # 1 needs 25 future steps (5 s = 125 frames): prediction frames up to 199 - 125 = 74 -> 0, 25, 50
    assert {f for f, t in frames if t == 1} == {0, 25, 50}
    assert {f for f, t in frames if t == 2} == set()  # never 5 s of future
    s = next(s for s in scenes if int(s.frame) == 50 and int(s.track_id[0]) == 1)
    assert s.track_id.tolist() == [1, 2, 3]
    assert s.hist_mask[0].tolist() == [False] * 4 + [True] * 11  # window: grid -4 .. 10
    assert s.hist_mask[1].tolist() == [False] * 8 + [True] * 7  # 2 exists from frame 20 (grid 4)
    assert not s.x[1, :8].any()
    assert s.fut_mask[0].all()
    assert s.fut_mask[1].tolist() == [True] * 2 + [False] * 23  # frames 55, 60
    assert s.fut_mask[2].sum() == 10  # frames 55 .. 100
    assert not s.y[1, 2:].any()
    # a looser rule takes targets with a shorter future
    loose = recording_scenes(rec, PreprocessConfig("round", stride=5, min_target_future=1))
    assert {int(s.frame) for s in loose if int(s.track_id[0]) == 2} == {25, 50}


def test_stride_sets_prediction_times(tmp_path: Path) -> None:
    write_round(tmp_path, 1, [straight_round(1, 0, 300, 0.0, 0.0, 5.0, 0.0)])
    rec = _one(tmp_path, "round", centre=(0.0, 0.0))
    for stride in (1, 3, 7):
        frames = [int(s.frame) for s in recording_scenes(rec, PreprocessConfig("round", stride=stride))]
        last = 299 - 5 * HORIZON_STEPS
        assert frames == list(range(0, last + 1, 5 * stride))


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"dataset": "ind"}, "unknown dataset 'ind'; valid: highd, round"),
        ({"dataset": "round", "stride": 0}, "stride must be >= 1"),
        ({"dataset": "round", "min_target_future": 26}, "min_target_future must be in 1..25"),
        ({"dataset": "round", "split": (0.5, 0.5, 0.5)}, "split must be three fractions"),
    ],
)
def test_config_validation(kwargs: dict[str, object], words: str) -> None:
    with pytest.raises(ValueError, match=words.replace("(", r"\(")):
        PreprocessConfig(**kwargs)  # type: ignore[arg-type]
