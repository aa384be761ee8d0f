"""The dense GAT+ path (``ModelConfig.gnn = "dense"``) against PyG's GATv2Conv: the same parameters,
the same predictions and gradients, checkpoints interchangeable, and the padding helpers."""

from __future__ import annotations

from typing import Any

import pytest
import torch

from mtpgo.models.build import build_model, with_legacy_defaults
from mtpgo.models.config import ModelConfig
from mtpgo.models.dense import DenseGraph, dense_mask, dense_slots, dense_sq_dist
from mtpgo.models.losses import nll_loss
from mtpgo.models.network import GATPlus
from mtpgo.models.predictor import MTPGO
from mtpgo.models.random_scenes import random_batch

torch.set_num_threads(1)

TINY: dict[str, Any] = {"hidden": 16, "components": 3, "history_steps": 6}


def _pair(motion: str, **extra: Any) -> tuple[MTPGO, MTPGO]:
    torch.manual_seed(0)
    pyg = build_model({"motion": motion, "gnn": "pyg", **TINY, **extra})
    dense = build_model({"motion": motion, "gnn": "dense", **TINY, **extra})
    dense.load_state_dict(pyg.state_dict())  # same keys: raises if they differ
    return pyg, dense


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
    want = layer(x, edge_index, sq_edges)
    (g_want,) = torch.autograd.grad(want.square().sum(), x)
    slots = dense_slots(batch)
    graph = DenseGraph(slots.node, slots.slot, dense_mask(slots, present), dense_sq_dist(slots, pos))
    got = layer.forward_dense(x, graph)
    (g_got,) = torch.autograd.grad(got.square().sum(), x)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(g_got, g_want, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("motion", ["2xi", "st", "node2"])
def test_full_model_predictions_and_gradients_agree(motion: str) -> None:
    pyg, dense = _pair(motion)
    batch = random_batch(3, agents=(3, 4, 1, 6), history=6)
    for model in (pyg, dense):
        model.eval()
    with torch.no_grad():
        want, got = pyg(batch), dense(batch)
    for a, b in zip(got, want, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)
    grads = []
    for model in (pyg, dense):
        pred = model(batch)
        nll_loss(pred.pi, pred.mean, pred.cov, batch.y[..., :2], batch.fut_mask).backward()
        grads.append({n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None})
    assert grads[0].keys() == grads[1].keys() and grads[0]
    for name, g in grads[0].items():
        # float32 sums in a different order: an element's error scales with the tensor's largest terms
        # (ST once missed by 2e-4 on one element of a gradient whose largest is 228)
        atol = 1e-5 * (1.0 + float(g.abs().max()))
        torch.testing.assert_close(grads[1][name], g, rtol=1e-3, atol=atol, msg=name)


def test_stored_configs_without_the_newer_fields_read_as_before() -> None:
    data = ModelConfig(gnn="dense").to_dict()
    del data["gnn"], data["scale_inputs"]
    legacy = ModelConfig.from_dict(with_legacy_defaults(data))
    assert legacy.gnn == "pyg" and legacy.scale_inputs is False
    assert ModelConfig.from_dict(data).scale_inputs is True  # a new config gets the defaults
    with pytest.raises(ValueError, match="gnn"):
        ModelConfig(gnn="sparse")
