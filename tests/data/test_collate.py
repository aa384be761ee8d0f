"""The one collate: caches, loader batches and the service's batches are the same concatenation."""

from __future__ import annotations

import pytest
import torch
from torch.utils.data import Subset
from torch_geometric.data import Batch, Data

from mtpgo.collate import NODE_KEYS, SCENE_KEYS, collate, collate_batch, scene_index
from mtpgo.data.dataset import SceneDataset, collate_scenes, make_loader
from mtpgo.models.random_scenes import random_scene


def _scenes(n: int, seed: int = 0) -> list[Data]:
    gen = torch.Generator().manual_seed(seed)
    return [random_scene(gen, 1 + (3 * i) % 7, history=6) for i in range(n)]


def _assert_same(a: Batch, b: Batch) -> None:
    keys = set(a.keys()) - {"num_nodes"}  # PyG's bookkeeping of random_scene's explicit node count
    assert keys == set(b.keys()) - {"num_nodes"} == {*SCENE_KEYS, "ptr", "batch"}
    for key in keys:
        assert a[key].dtype == b[key].dtype and torch.equal(a[key], b[key]), key
    assert a.num_graphs == b.num_graphs and a.num_nodes == b.num_nodes


def test_collate_batch_is_what_pyg_batching_gives() -> None:
    scenes = _scenes(9)
    _assert_same(collate_batch(scenes), Batch.from_data_list(scenes))


def test_a_loader_batch_is_the_collate_of_its_scenes() -> None:
    scenes = _scenes(23, seed=1)
    ds = SceneDataset.from_scenes(scenes, "round")
    order = [5, 0, 22, 7, 7, -1]  # any order, repeats, negative indices
    [run] = ds.__getitems__(order)
    _assert_same(collate_batch([run]), Batch.from_data_list([scenes[i] for i in order]))
    sub = Subset(ds, [3, 4, 9, 10, 11])
    batches = list(make_loader(sub, batch_size=2))
    assert [int(b.num_graphs) for b in batches] == [2, 2, 1]
    _assert_same(batches[1], Batch.from_data_list([scenes[9], scenes[10]]))
    with pytest.raises(IndexError, match="out of range for 23 scenes"):
        ds.__getitems__([3, 23])


def test_collated_runs_concatenate_into_one_layout() -> None:
    scenes = _scenes(10, seed=2)
    runs = [collate(scenes[:4]), collate(scenes[4:5]), scenes[5], collate(scenes[6:])]
    whole = collate(scenes)
    joined = collate(runs)
    assert joined.keys() == whole.keys() == {*SCENE_KEYS, "ptr"}
    for key in whole:
        assert torch.equal(joined[key], whole[key]), key
    sizes = torch.tensor([s.num_nodes for s in scenes])
    assert torch.equal(scene_index(whole["ptr"]), torch.repeat_interleave(torch.arange(10), sizes))
    # empty runs drop out; no scenes at all is the data set's empty layout
    empty = collate_scenes([], "round")
    assert len(empty["ptr"]) == 1 and empty["x"].shape[1:] == (15, 9)
    assert torch.equal(collate_scenes([empty, whole, empty], "round")["ptr"], whole["ptr"])


def test_collate_keeps_the_asked_attributes_and_refuses_nonsense() -> None:
    scenes = _scenes(3)
    part = collate(scenes, ("x", "length"))
    assert set(part) == {"x", "length", "ptr"} and part["x"].shape[0] == int(part["ptr"][-1])
    with pytest.raises(ValueError, match="at least one scene"):
        collate([])
    with pytest.raises(ValueError, match="node attribute"):
        collate(scenes, ("origin",))
    assert set(NODE_KEYS) < set(SCENE_KEYS)
