"""GAT+ layer, graph-GRU cell and the reference's edge-list scene graphs against hand-written references."""

from __future__ import annotations

import itertools

import pytest
import torch
import torch.nn.functional as F
from _pyg_reference import dense_edges, edge_sq_dist, present_edges, scene_edges, scene_graph

from mtpgo.models.dense import DenseGraph, dense_mask, dense_slots
from mtpgo.models.network import GATPlus, GraphGRUCell, temporal_attention

torch.set_num_threads(1)


def _pairs(edge_index: torch.Tensor) -> set[tuple[int, int]]:
    return {(int(a), int(b)) for a, b in edge_index.t()}


@pytest.mark.parametrize("batch", [[0, 0, 0, 1, 1, 2], [2, 0, 1, 0, 2, 2, 1, 0], [0], [0, 1, 2], []])
def test_scene_edges_is_every_within_scene_pair(batch: list[int]) -> None:
    b = torch.tensor(batch, dtype=torch.long)
    ei = scene_edges(b)
    expected = {(i, j) for i, j in itertools.permutations(range(len(batch)), 2) if batch[i] == batch[j]}
    assert ei.shape == (2, len(expected))
    assert _pairs(ei) == expected  # no self loops, no cross-scene edges, no duplicates


def test_present_edges_and_distances() -> None:
    ei = scene_edges(torch.tensor([0, 0, 0]))
    present = torch.tensor([[True, True], [True, False], [False, True]])  # (N, T)
    live = present_edges(ei, present)
    for e, (i, j) in enumerate(ei.t().tolist()):
        assert live[e].tolist() == [present[i, 0] & present[j, 0], present[i, 1] & present[j, 1]]
    pos = torch.tensor([[0.0, 0.0], [3.0, 4.0], [1.0, 0.0]])
    sq = edge_sq_dist(ei, pos)
    for e, (i, j) in enumerate(ei.t().tolist()):
        assert sq[e].item() == pytest.approx(float(((pos[i] - pos[j]) ** 2).sum()))


def _complete(batch: torch.Tensor, sq_dist: torch.Tensor | None = None) -> DenseGraph:
    """Every scene fully connected; ``sq_dist`` (S, A, A) any squared distances (default: zero)."""
    slots = dense_slots(batch)
    mask = dense_mask(slots, torch.ones_like(batch, dtype=torch.bool))
    return DenseGraph(slots.node, slots.slot, mask, torch.zeros(mask.shape) if sq_dist is None else sq_dist)


def _gat_plus_reference(layer: GATPlus, x: torch.Tensor, ei: torch.Tensor, sq: torch.Tensor) -> torch.Tensor:
    """GAT+ written out edge by edge from the layer's own parameters (heads averaged)."""
    gat = layer.gat
    heads, out = gat.heads, gat.out_channels
    xl = gat.lin_l(x).view(-1, heads, out)
    xr = gat.lin_r(x).view(-1, heads, out)
    w = torch.exp(-sq / layer.bandwidth**2)
    ew = gat.lin_edge(w[:, None]).view(-1, heads, out)
    result = layer.lin(x).clone()
    for i in range(x.shape[0]):
        incoming = [e for e in range(ei.shape[1]) if ei[1, e] == i]
        if not incoming:
            continue
        acc = torch.zeros(heads, out)
        scores = torch.stack(
            [(gat.att[0] * F.leaky_relu(xl[ei[0, e]] + xr[i] + ew[e], 0.2)).sum(-1) for e in incoming]
        )  # (deg, heads)
        alpha = torch.softmax(scores, dim=0)
        for a, e in zip(alpha, incoming, strict=True):
            acc = acc + a[:, None] * xl[ei[0, e]]
        result[i] = result[i] + acc.mean(0)
    return result


@pytest.mark.parametrize("heads", [1, 2])
def test_gat_plus_matches_reference(heads: int) -> None:
    torch.manual_seed(0)
    layer = GATPlus(5, 4, heads=heads, bandwidth=20.0)
    x = torch.randn(6, 5)
    graph = _complete(torch.tensor([0, 0, 0, 1, 1, 2]), torch.rand(3, 3, 3) * 900.0)  # node 5 is alone
    ei, sq = dense_edges(graph)
    out = layer(x, graph)
    torch.testing.assert_close(out, _gat_plus_reference(layer, x, ei, sq), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out[5], layer.lin(x[5]))  # no neighbours: centre map only


def test_bandwidth_is_positive_learnable_and_initialised() -> None:
    layer = GATPlus(3, 2, bandwidth=20.0)
    assert layer.bandwidth.item() == pytest.approx(20.0)
    with torch.no_grad():
        layer.log_bandwidth.fill_(-50.0)
    assert layer.bandwidth.item() > 0
    layer.reset_parameters()
    x = torch.randn(3, 3)
    pos = torch.tensor([[0.0, 0.0], [3.0, 1.0], [20.0, 0.0]])
    graph = scene_graph(torch.zeros(3, dtype=torch.long), torch.ones(3, dtype=torch.bool), pos)
    layer(x, graph).sum().backward()
    assert layer.log_bandwidth.grad is not None and layer.log_bandwidth.grad.abs() > 0


def test_graph_gru_cell_follows_the_gru_equations() -> None:
    torch.manual_seed(1)
    cell = GraphGRUCell(3, 4)
    with torch.no_grad():
        cell.bias.uniform_(-0.5, 0.5)
    x, h = torch.randn(5, 3), torch.randn(5, 4)
    graph = _complete(torch.tensor([0, 0, 1, 1, 1]), torch.rand(2, 3, 3) * 100.0)
    gx = cell.gnn_x(x, graph)
    gh = cell.gnn_h(h, graph)
    b = cell.bias
    r = torch.sigmoid(gx[:, :4] + gh[:, :4] + b[:4])
    z = torch.sigmoid(gx[:, 4:8] + gh[:, 4:8] + b[4:8])
    cand = torch.tanh(gx[:, 8:] + r * gh[:, 8:] + b[8:])
    torch.testing.assert_close(cell(x, h, graph), (1 - z) * cand + z * h)


def test_gnn_stack_depth() -> None:
    cell = GraphGRUCell(3, 4, layers=3, heads=2)
    assert len(cell.gnn_x.layers) == 3
    assert [(g.in_channels, g.out_channels) for g in cell.gnn_x.layers] == [(3, 4), (4, 4), (4, 12)]
    out = cell(torch.randn(4, 3), torch.zeros(4, 4), _complete(torch.zeros(4, dtype=torch.long)))
    assert out.shape == (4, 4) and torch.isfinite(out).all()


def test_temporal_attention_with_the_key_projection_folded_into_the_query() -> None:
    # the decoder attends with query W_k^T q over the encoder states: the attention over keys
    # W_k enc_t + b_k, whose bias adds the same b_k . q to every step's logit
    torch.manual_seed(3)
    n, t, c = 6, 5, 4
    enc, query = torch.randn(n, t, c), torch.randn(n, c)
    weight, bias = torch.randn(c, c), torch.randn(c)
    mask = torch.rand(n, t) < 0.7
    mask[:, -1] = True
    keys = enc @ weight.T + bias
    logits = (keys @ query[:, :, None])[..., 0] * 0.5
    alpha = torch.softmax(logits.masked_fill(~mask, -torch.inf), dim=-1)
    expected = (alpha[:, :, None] * enc).sum(1)
    torch.testing.assert_close(temporal_attention(query @ weight, enc, mask, 0.5), expected)
