"""The dense GAT+ layer, the one the models run, against its reference, PyG's GATv2Conv on the same
weights (``tests/_pyg_reference.py``): the same parameters, the same predictions and gradients, the same
graphs; stored configs whatever their ``gnn``; and the padding helpers."""

from __future__ import annotations

from contextlib import nullcontext
from typing import Any

import pytest
import torch
from _pyg_reference import (
    dense_edges,
    edge_sq_dist,
    present_edges,
    pyg_gat_plus,
    pyg_layers,
    scene_edges,
    scene_graph,
)
from torch_geometric.nn import GATv2Conv

from mtpgo.models.build import build_model, with_legacy_defaults
from mtpgo.models.config import ModelConfig
from mtpgo.models.dense import dense_mask, dense_slots, dense_sq_dist
from mtpgo.models.losses import nll_loss
from mtpgo.models.network import GATPlus, GATv2Weights
from mtpgo.models.random_scenes import random_batch

torch.set_num_threads(1)

TINY: dict[str, Any] = {"hidden": 16, "components": 3, "history_steps": 6}


def test_slots_pad_unsorted_batches_and_invert() -> None:
    batch = torch.tensor([1, 0, 1, 2, 1, 0])
    slots = dense_slots(batch)
    assert slots.node.shape == (3, 3)
    assert slots.valid.tolist() == [[True, True, False], [True, True, True], [True, False, False]]
    assert slots.node[slots.valid].tolist() == [1, 5, 0, 2, 4, 3]  # scene-major, node order within
    torch.testing.assert_close(slots.node.flatten()[slots.slot], torch.arange(6))


def test_mask_and_distances_follow_presence_and_positions() -> None:
    slots = dense_slots(torch.tensor([0, 0, 0, 1]))
    present = torch.tensor([True, False, True, True])
    mask = dense_mask(slots, present)
    assert mask[0].tolist() == [[False, False, True], [False, False, False], [True, False, False]]
    assert not mask[1].any()  # a lone agent has no edges (and padding never does)
    pos = torch.tensor([[0.0, 0.0], [3.0, 4.0], [1.0, 1.0], [9.0, 9.0]])
    sq = dense_sq_dist(slots, pos)
    assert sq[0, 0, 1].item() == 25.0 and sq[0, 2, 0].item() == 2.0 and sq[0, 1, 1].item() == 0.0


@pytest.mark.parametrize("heads", [1, 3])
def test_gat_plus_layer_matches_pyg_values_and_gradients(heads: int) -> None:
    torch.manual_seed(1)
    layer = GATPlus(5, 4, heads=heads)
    batch = torch.tensor([0, 0, 0, 1, 1, 2])
    present = torch.tensor([True, True, False, True, True, True])
    pos = torch.randn(6, 2) * 5
    x = torch.randn(6, 5, requires_grad=True)
    src, dst = torch.meshgrid(torch.arange(6), torch.arange(6), indexing="ij")
    keep = (batch[src] == batch[dst]) & (src != dst) & present[src] & present[dst]
    edge_index = torch.stack([src[keep], dst[keep]])
    sq_edges = (pos[edge_index[0]] - pos[edge_index[1]]).pow(2).sum(-1)
    want = pyg_gat_plus(layer, x, edge_index, sq_edges)
    params = [x, *layer.parameters()]
    g_want = torch.autograd.grad(want.square().sum(), params)
    got = layer(x, scene_graph(batch, present, pos))
    g_got = torch.autograd.grad(got.square().sum(), params)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    for a, b in zip(g_got, g_want, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("heads", [1, 2])
def test_attention_weights_are_gatv2convs_names_shapes_and_initialisation(heads: int) -> None:
    torch.manual_seed(7)
    conv = GATv2Conv(5, 4, heads=heads, concat=False, add_self_loops=False, edge_dim=1, bias=False)
    after_conv = torch.rand(3)
    torch.manual_seed(7)
    ours = GATv2Weights(5, 4, heads)
    after_ours = torch.rand(3)
    want, got = conv.state_dict(), ours.state_dict()
    assert list(got) == list(want)  # the names checkpoints store, in PyG's order
    for name, value in want.items():
        assert torch.equal(got[name], value), name  # the same draws: a seeded training starts as before
    assert torch.equal(after_ours, after_conv)
    ours.load_state_dict(conv.state_dict(), strict=True)


def test_dense_graphs_are_the_edge_lists_of_the_present_agents() -> None:
    batch = torch.tensor([1, 0, 1, 2, 1, 0, 0])
    present = torch.tensor([True, True, False, True, True, True, True])
    pos = torch.randn(7, 2) * 10
    edge_index, sq = dense_edges(scene_graph(batch, present, pos))
    want = scene_edges(batch)
    want = want[:, present_edges(want, present)]
    pairs = {(int(a), int(b)): float(d) for (a, b), d in zip(edge_index.t(), sq, strict=True)}
    assert len(pairs) == edge_index.shape[1]  # no duplicates
    assert set(pairs) == {(int(a), int(b)) for a, b in want.t()}
    for (a, b), d in zip(want.t().tolist(), edge_sq_dist(want, pos).tolist(), strict=True):
        assert pairs[(a, b)] == pytest.approx(d)


def _gradients(model: torch.nn.Module, batch: Any, reference: bool) -> dict[str, torch.Tensor]:
    model.zero_grad(set_to_none=True)
    with pyg_layers() if reference else nullcontext():
        pred = model(batch)
    nll_loss(pred.pi, pred.mean, pred.cov, batch.y[..., :2], batch.fut_mask).backward()
    return {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}


@pytest.mark.parametrize("motion", ["2xi", "st", "node2"])
def test_full_model_predictions_and_gradients_agree_with_pyg(motion: str) -> None:
    torch.manual_seed(0)
    model = build_model({"motion": motion, **TINY}).eval()
    batch = random_batch(3, agents=(3, 4, 1, 6), history=6)
    with torch.no_grad():
        got = model(batch)
        with pyg_layers():
            want = model(batch)
    for a, b in zip(got, want, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)
    reference, dense = _gradients(model, batch, True), _gradients(model, batch, False)
    assert reference.keys() == dense.keys() and reference
    for name, g in reference.items():
        # float32 sums in a different order: an element's error scales with the tensor's largest terms
        # (ST once missed by 2e-4 on one element of a gradient whose largest is 228)
        atol = 1e-5 * (1.0 + float(g.abs().max()))
        torch.testing.assert_close(dense[name], g, rtol=1e-3, atol=atol, msg=name)


@pytest.mark.parametrize("gnn", ["pyg", "dense", None])
def test_every_gnn_value_reads_the_same_weights_and_runs_the_same_model(gnn: str | None) -> None:
    torch.manual_seed(0)
    model = build_model({"motion": "2xi", **TINY}).eval()
    data = model.config.to_dict()
    if gnn is None:
        del data["gnn"]  # a config written before the field existed
    else:
        data["gnn"] = gnn
    other = build_model(with_legacy_defaults(data))  # only a missing gnn is filled in
    other.load_state_dict(model.state_dict(), strict=True)
    batch = random_batch(4, agents=(3, 2), history=6)
    with torch.no_grad():
        for a, b in zip(other.eval()(batch), model(batch), strict=True):
            assert torch.equal(a, b)


def test_stored_configs_without_the_newer_fields_read_as_before() -> None:
    data = ModelConfig(gnn="dense").to_dict()
    del data["gnn"], data["scale_inputs"]
    legacy = ModelConfig.from_dict(with_legacy_defaults(data))
    assert legacy.gnn == "pyg" and legacy.scale_inputs is False
    assert ModelConfig.from_dict(data).scale_inputs is True  # a new config gets the defaults
    assert ModelConfig().gnn == "dense"
    with pytest.raises(ValueError, match="gnn"):
        ModelConfig(gnn="sparse")
