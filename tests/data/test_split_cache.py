"""Recording-level split without leakage, the on-disk cache (hit/miss), the dataset and the PyG loader."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch
from _data_recordings import straight_round, write_round
from torch_geometric.data import Batch

from mtpgo.data.cache import SPLITS, load_manifest, load_split, prepare, split_recordings
from mtpgo.data.dataset import SceneDataset, make_loader
from mtpgo.data.preprocess import PreprocessConfig, recording_scenes
from mtpgo.data.readers import read_recordings

CENTRE = (0.0, 0.0)


def test_split_is_seeded_disjoint_and_complete() -> None:
    ids = list(range(1, 21))
    a = split_recordings(ids, (0.7, 0.15, 0.15), seed=3)
    assert a == split_recordings(list(reversed(ids)), (0.7, 0.15, 0.15), seed=3)  # order of input ignored
    assert [len(a[s]) for s in SPLITS] == [14, 3, 3]
    assert sorted(i for s in SPLITS for i in a[s]) == ids
    assert a != split_recordings(ids, (0.7, 0.15, 0.15), seed=4)


def test_split_gives_every_positive_fraction_a_recording() -> None:
    out = split_recordings([5, 6, 7], (0.8, 0.1, 0.1), seed=0)
    assert [len(out[s]) for s in SPLITS] == [1, 1, 1]
    assert split_recordings([5, 6], (1.0, 0.0, 0.0), seed=0) == {"train": [5, 6], "val": [], "test": []}
    with pytest.raises(
        ValueError, match=r"2 recording\(s\) cannot fill the splits \['train', 'val', 'test'\]"
    ):
        split_recordings([1, 2], (0.7, 0.15, 0.15), seed=0)
    with pytest.raises(ValueError, match="recording ids must be unique"):
        split_recordings([1, 1, 2], (0.7, 0.15, 0.15), seed=0)


def _raw(folder: Path, n_recordings: int = 4) -> Path:
    for r in range(1, n_recordings + 1):
        cars = [straight_round(t, 10 * t, 180, -20.0 + 3 * t, 2.0 * (t % 3), 5.0, 0.0) for t in range(1, 6)]
        write_round(folder, r, cars)  # track ids 1..5 in every recording: only the split keeps them apart
    return folder


def test_prepare_then_cache_hit_then_miss_on_change(tmp_path: Path) -> None:
    raw, cache = _raw(tmp_path / "raw"), tmp_path / "cache"
    config = PreprocessConfig("round", stride=2, split=(0.5, 0.25, 0.25), seed=1)
    first = prepare(raw, cache, config, centre=CENTRE, workers=1)
    assert first["cached"] is False
    files = {s: cache / "round" / f"{s}.pt" for s in SPLITS}
    stamps = {s: p.stat().st_mtime_ns for s, p in files.items()}
    second = prepare(raw, cache, config, centre=CENTRE, workers=1)
    assert second["cached"] is True and second["key"] == first["key"]
    assert {s: p.stat().st_mtime_ns for s, p in files.items()} == stamps
    # parameters, centre and content all key the cache
    assert (
        prepare(
            raw, cache, PreprocessConfig("round", stride=3, split=(0.5, 0.25, 0.25)), centre=CENTRE, workers=1
        )["cached"]
        is False
    )
    assert prepare(raw, cache, config, centre=(1.0, 0.0), workers=1)["cached"] is False
    prepare(raw, cache, config, centre=CENTRE, workers=1)
    tracks = raw / "02_tracks.csv"
    tracks.write_text(tracks.read_text().replace(",5.0,", ",5.5,", 1))
    third = prepare(raw, cache, config, centre=CENTRE, workers=1)
    assert third["cached"] is False and third["key"] != first["key"]
    assert prepare(raw, cache, config, centre=CENTRE, workers=1, force=True)["cached"] is False


def test_cached_splits_match_direct_preprocessing_and_do_not_leak(tmp_path: Path) -> None:
    raw, cache = _raw(tmp_path / "raw"), tmp_path / "cache"
    config = PreprocessConfig("round", stride=2, split=(0.5, 0.25, 0.25), seed=1)
    manifest = prepare(raw, cache, config, centre=CENTRE, workers=1)
    assert load_manifest(cache, "round")["key"] == manifest["key"]  # type: ignore[index]
    splits = {s: load_split(cache, "round", s) for s in SPLITS}
    seen: dict[tuple[int, int], str] = {}
    for name, ds in splits.items():
        assert isinstance(ds, SceneDataset) and len(ds) == manifest["samples"][name] > 0
        rec_ids = set(ds.tensors["recording_id"].tolist())
        assert rec_ids == set(manifest["recordings"][name])
        for i in range(len(ds)):
            s = ds[i]
            for tid in s.track_id.tolist():
                key = (int(s.recording_id), tid)
                assert seen.setdefault(key, name) == name  # no (recording, track) in two splits
    direct = {}
    for rec in read_recordings(raw, "round", centre=CENTRE):
        direct[rec.recording_id] = recording_scenes(rec, config)
    rec_id = manifest["recordings"]["val"][0]
    val = splits["val"]
    for a, b in zip([val[i] for i in range(len(val))], direct[rec_id], strict=True):
        for key in b.keys():  # noqa: SIM118 (Data.keys is a method)
            torch.testing.assert_close(a[key], b[key])
    raw_dict = torch.load(cache / "round" / "val.pt", weights_only=True)
    assert set(raw_dict) >= {"x", "ptr", "origin"}


def test_loader_batches_scenes(tmp_path: Path) -> None:
    raw = _raw(tmp_path / "raw", 1)
    [rec] = read_recordings(raw, "round", centre=CENTRE)
    ds = SceneDataset.from_scenes(recording_scenes(rec, PreprocessConfig("round", stride=1)), "round")
    loader = make_loader(ds, batch_size=4, shuffle=True, seed=0)
    batch = next(iter(loader))
    assert isinstance(batch, Batch) and batch.num_graphs == 4
    assert batch.x.shape[1:] == (15, 9) and batch.origin.shape == (4, 2) and batch.flip.shape == (4,)
    assert int(batch.is_target.sum()) == 4
    assert [int(b.num_graphs) for b in make_loader(ds, batch_size=4, seed=0)] == [4] * (len(ds) // 4) + (
        [len(ds) % 4] if len(ds) % 4 else []
    )
    first = [b.frame.tolist() for b in make_loader(ds, batch_size=4, shuffle=True, seed=0)]
    assert first == [b.frame.tolist() for b in make_loader(ds, batch_size=4, shuffle=True, seed=0)]
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_load_split_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="run `mtpgo data prepare --dataset round"):
        load_split(tmp_path, "round", "train")
    with pytest.raises(ValueError, match="unknown split 'dev'; valid: train, val, test"):
        load_split(tmp_path, "round", "dev")


@pytest.mark.slow
def test_prepare_in_parallel_equals_serial(tmp_path: Path) -> None:
    raw = _raw(tmp_path / "raw")
    config = PreprocessConfig("round", stride=2, split=(0.5, 0.25, 0.25))
    prepare(raw, tmp_path / "a", config, centre=CENTRE, workers=1)
    prepare(raw, tmp_path / "b", config, centre=CENTRE, workers=2)
    for s in SPLITS:
        a = torch.load(tmp_path / "a" / "round" / f"{s}.pt", weights_only=True)
        b = torch.load(tmp_path / "b" / "round" / f"{s}.pt", weights_only=True)
        for key in a:
            torch.testing.assert_close(a[key], b[key])
    shutil.rmtree(tmp_path / "raw")


def test_spread_samples_the_whole_split() -> None:
    from mtpgo.data.dataset import spread

    assert spread(10, 3) == [0, 3, 6] and spread(3, 5) == [0, 1, 2] and spread(0, 4) == spread(5, 0) == []
    picked = spread(74610, 512)
    assert len(set(picked)) == 512 and picked[-1] > 74000  # reaches the last recordings too
