r"""Graph layers of MTP-GO: the GAT+ layer, the graph-GRU cell and the scene graphs they run on.

Graphs: at each time step the agents present in a scene are fully connected (no self loops), and
edges never cross scenes. :func:`scene_edges` builds every within-scene pair of a PyG batch once
(vectorised over the ``batch`` vector); a time step's graph is the subset whose two ends are present
(:func:`present_edges`). The edge attribute is the squared distance between the two agents; each GAT+
layer turns it into the weight :math:`w = \exp(-d^2 / b^2)` with its own learnable bandwidth ``b``.
"""

from __future__ import annotations

import itertools
import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch_geometric.nn import GATv2Conv

__all__ = ["GNN", "GATPlus", "GraphGRUCell", "edge_sq_dist", "present_edges", "scene_edges"]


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


class GATPlus(nn.Module):
    r"""GAT+: a GATv2 attention over the neighbours plus a linear map of the centre node.

    .. math::
        x_i' = W x_i + \sum_{j \in \mathcal{N}(i)} \alpha_{ij} \Theta_l x_j, \qquad
        \alpha_{ij} = \operatorname{softmax}_j\!\big(a^\top \operatorname{LeakyReLU}(\Theta_r x_i +
        \Theta_l x_j + \Theta_e w_{ij})\big), \qquad w_{ij} = e^{-d_{ij}^2 / b^2}

    (GATv2 without self loops, edge dimension 1; heads are averaged.) The bandwidth ``b`` [m] is
    stored as its logarithm, so it stays positive.

    Args:
        in_channels: input size.
        out_channels: output size.
        heads: attention heads (averaged).
        bandwidth: initial bandwidth ``b`` [m].

    Shapes:
        x (N, in_channels), edge_index (2, E), sq_dist (E,) -> (N, out_channels).
    """

    def __init__(self, in_channels: int, out_channels: int, heads: int = 1, bandwidth: float = 20.0) -> None:
        super().__init__()
        self.in_channels, self.out_channels, self.heads = in_channels, out_channels, heads
        self.initial_bandwidth = bandwidth
        self.gat = GATv2Conv(
            in_channels, out_channels, heads=heads, concat=False, add_self_loops=False, edge_dim=1, bias=False
        )
        self.lin = nn.Linear(in_channels, out_channels, bias=False)
        self.log_bandwidth = nn.Parameter(torch.empty(()))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Glorot weights, bandwidth back to its initial value."""
        self.gat.reset_parameters()
        nn.init.xavier_uniform_(self.lin.weight)
        with torch.no_grad():
            self.log_bandwidth.fill_(math.log(self.initial_bandwidth))

    @property
    def bandwidth(self) -> Tensor:
        """Current bandwidth [m] (positive)."""
        return self.log_bandwidth.exp()

    def forward(self, x: Tensor, edge_index: Tensor, sq_dist: Tensor) -> Tensor:
        weight = torch.exp(-sq_dist * torch.exp(-2.0 * self.log_bandwidth))  # (E,)
        out: Tensor = self.lin(x) + self.gat(x, edge_index, weight[:, None])
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.in_channels}, {self.out_channels}, heads={self.heads})"


class GNN(nn.Module):
    """A stack of GAT+ layers with ELU in between (``layers`` of them; widths in -> hidden -> out).

    Shapes:
        x (N, in_channels), edge_index (2, E), sq_dist (E,) -> (N, out_channels).
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        hidden: int,
        layers: int = 1,
        heads: int = 1,
        bandwidth: float = 20.0,
    ) -> None:
        super().__init__()
        widths = [in_channels] + [hidden] * (layers - 1) + [out_channels]
        self.layers = nn.ModuleList(
            GATPlus(a, b, heads=heads, bandwidth=bandwidth) for a, b in itertools.pairwise(widths)
        )

    def forward(self, x: Tensor, edge_index: Tensor, sq_dist: Tensor) -> Tensor:
        for i, layer in enumerate(self.layers):
            if i:
                x = F.elu(x)
            x = layer(x, edge_index, sq_dist)
        return x


class GraphGRUCell(nn.Module):
    r"""GRU cell whose two linear maps are GNNs (the paper's graph-GRU).

    .. math::
        [g^x_r \| g^x_z \| g^x_h] = \mathrm{GNN}_x(f_i), \qquad
        [g^h_r \| g^h_z \| g^h_h] = \mathrm{GNN}_h(h_{i-1}),

    .. math::
        r = \sigma(g^x_r + g^h_r + b_r), \quad z = \sigma(g^x_z + g^h_z + b_z), \quad
        \tilde h = \tanh(g^x_h + r \odot g^h_h + b_h), \quad h_i = (1 - z) \odot \tilde h + z \odot h_{i-1}.

    The input GNN can be evaluated ahead of time for many steps at once (:meth:`input_gates`), since
    it does not depend on ``h``; :meth:`step` then finishes the update.

    Args:
        input_size: size of ``f``.
        hidden: size of ``h``.
        layers, heads, bandwidth: of both GNNs (see :class:`GNN`).

    Shapes:
        f (N, input_size), h (N, hidden), edge_index (2, E), sq_dist (E,) -> (N, hidden).
    """

    def __init__(
        self, input_size: int, hidden: int, layers: int = 1, heads: int = 1, bandwidth: float = 20.0
    ) -> None:
        super().__init__()
        self.hidden = hidden
        self.gnn_x = GNN(input_size, 3 * hidden, hidden, layers, heads, bandwidth)
        self.gnn_h = GNN(hidden, 3 * hidden, hidden, layers, heads, bandwidth)
        self.bias = nn.Parameter(torch.zeros(3 * hidden))

    def input_gates(self, f: Tensor, edge_index: Tensor, sq_dist: Tensor) -> Tensor:
        """``GNN_x(f) + b``, shape (N, 3 * hidden)."""
        out: Tensor = self.gnn_x(f, edge_index, sq_dist) + self.bias
        return out

    def step(self, gx: Tensor, h: Tensor, edge_index: Tensor, sq_dist: Tensor) -> Tensor:
        """Finish the update from precomputed input gates ``gx`` (N, 3 * hidden)."""
        gh = self.gnn_h(h, edge_index, sq_dist)
        xr, xz, xh = gx.chunk(3, dim=-1)
        hr, hz, hh = gh.chunk(3, dim=-1)
        r = torch.sigmoid(xr + hr)
        z = torch.sigmoid(xz + hz)
        cand = torch.tanh(xh + r * hh)
        return (1.0 - z) * cand + z * h

    def forward(self, f: Tensor, h: Tensor, edge_index: Tensor, sq_dist: Tensor) -> Tensor:
        return self.step(self.input_gates(f, edge_index, sq_dist), h, edge_index, sq_dist)
