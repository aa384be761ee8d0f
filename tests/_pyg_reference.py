"""PyG's GATv2Conv as the reference of the dense GAT+ layer, and the edge-list scene graphs it runs on.

The model runs one GAT+ implementation, over dense padded scene graphs
(:class:`mtpgo.models.network.GATPlus`). Its first implementation ran PyG's ``GATv2Conv`` over an edge
list of every within-scene pair; it lives on here, on the same parameters, so that the tests compare the
dense layer (values and gradients) with PyG's:

- :func:`scene_edges`, :func:`present_edges`, :func:`edge_sq_dist`: the edge-list graphs;
- :func:`pyg_gat_plus`: GAT+ through ``GATv2Conv`` on a layer's own parameters (gradients reach them);
- :func:`dense_edges`: a dense graph's edges as an edge list over the same rows;
- :func:`pyg_layers`: every GAT+ layer of a model computed by :func:`pyg_gat_plus` (a whole rollout
  through PyG's layer on the model's weights).
"""

from __future__ import annotations

import contextlib
import weakref
from collections.abc import Iterator

import torch
from torch import Tensor
from torch_geometric.nn import GATv2Conv

from mtpgo.models.dense import DenseGraph, dense_mask, dense_slots, dense_sq_dist
from mtpgo.models.network import NEGATIVE_SLOPE, GATPlus

__all__ = [
    "dense_edges",
    "edge_sq_dist",
    "present_edges",
    "pyg_conv",
    "pyg_gat_plus",
    "pyg_layers",
    "scene_edges",
    "scene_graph",
]


def scene_edges(batch: Tensor) -> Tensor:
    """Every ordered pair of distinct nodes in the same scene.

    Vectorised (no loop over scenes); ``batch`` need not be sorted.

    Args:
        batch: (N,) int64 scene index of every node.

    Returns:
        (2, E) int64 edge index, ``E = sum_b n_b (n_b - 1)``, row 0 the source, row 1 the target.
    """
    n = batch.shape[0]
    order = torch.argsort(batch, stable=True)
    sb = batch[order]  # scene index in sorted order
    counts = torch.bincount(sb)  # (B,)
    start = torch.cumsum(counts, 0) - counts  # first sorted position of every scene
    size = counts[sb]  # (N,) size of each node's scene
    src = torch.repeat_interleave(torch.arange(n, device=batch.device), size)  # (sum n_b^2,)
    first = torch.repeat_interleave(torch.cumsum(size, 0) - size, size)
    dst = start[sb[src]] + torch.arange(src.shape[0], device=batch.device) - first
    keep = src != dst
    return torch.stack([order[src[keep]], order[dst[keep]]])


def present_edges(edge_index: Tensor, present: Tensor) -> Tensor:
    """(E,) or (E, T) bool: both ends of an edge present (``present`` is (N,) or (N, T) bool)."""
    return present[edge_index[0]] & present[edge_index[1]]


def edge_sq_dist(edge_index: Tensor, pos: Tensor) -> Tensor:
    """Squared distance between the ends of every edge; ``pos`` (N, ..., 2) gives (E, ...)."""
    return (pos[edge_index[0]] - pos[edge_index[1]]).pow(2).sum(-1)


def scene_graph(batch: Tensor, present: Tensor, pos: Tensor) -> DenseGraph:
    """The dense graph of one time step: the agents ``present`` (N,) of every scene, at ``pos`` (N, 2)."""
    slots = dense_slots(batch)
    return DenseGraph(slots.node, slots.slot, dense_mask(slots, present), dense_sq_dist(slots, pos))


def dense_edges(graph: DenseGraph) -> tuple[Tensor, Tensor]:
    """The edges of ``graph.mask`` as an edge list over the rows: (2, E) source/target rows and the (E,)
    squared distances (edge j -> i of graph s is row ``node[s, j]`` -> row ``node[s, i]``)."""
    s, i, j = graph.mask.nonzero(as_tuple=True)
    return torch.stack([graph.node[s, j], graph.node[s, i]]), graph.sq_dist[s, i, j]


_CONVS: weakref.WeakKeyDictionary[GATPlus, GATv2Conv] = weakref.WeakKeyDictionary()


def pyg_conv(layer: GATPlus) -> GATv2Conv:
    """PyG's ``GATv2Conv`` holding ``layer``'s own attention parameters (shared, not copied)."""
    conv = _CONVS.get(layer)
    if conv is None:
        with torch.random.fork_rng(devices=[]):  # its initialisation must not move the caller's stream
            conv = GATv2Conv(
                layer.in_channels,
                layer.out_channels,
                heads=layer.heads,
                concat=False,
                negative_slope=NEGATIVE_SLOPE,
                add_self_loops=False,
                edge_dim=1,
                bias=False,
            )
        theirs = dict(conv.named_parameters())
        ours = dict(layer.gat.named_parameters())
        assert theirs.keys() == ours.keys(), (sorted(theirs), sorted(ours))
        for name, param in ours.items():
            assert theirs[name].shape == param.shape, name
            owner, _, leaf = name.rpartition(".")
            setattr(conv.get_submodule(owner) if owner else conv, leaf, param)
        _CONVS[layer] = conv
    return conv


def pyg_gat_plus(layer: GATPlus, x: Tensor, edge_index: Tensor, sq_dist: Tensor) -> Tensor:
    """``layer`` computed with PyG's ``GATv2Conv`` over an edge list: (K, in) rows, (2, E) edges and their
    (E,) squared distances -> (K, out)."""
    weight = torch.exp(-sq_dist * torch.exp(-2.0 * layer.log_bandwidth))  # (E,)
    out: Tensor = layer.lin(x) + pyg_conv(layer)(x, edge_index, weight[:, None])
    return out


def _reference_forward(layer: GATPlus, x: Tensor, graph: DenseGraph) -> Tensor:
    return pyg_gat_plus(layer, x, *dense_edges(graph))


@contextlib.contextmanager
def pyg_layers() -> Iterator[None]:
    """Inside, every :class:`GATPlus` layer runs PyG's ``GATv2Conv`` on its own weights."""
    dense = GATPlus.forward
    GATPlus.forward = _reference_forward  # type: ignore[method-assign]
    try:
        yield
    finally:
        GATPlus.forward = dense  # type: ignore[method-assign]
