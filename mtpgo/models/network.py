r"""Graph layers of MTP-GO: the GAT+ layer and the graph-GRU cell, over dense padded scene graphs.

Graphs: at each time step the agents present in a scene are fully connected (no self loops), and
edges never cross scenes. A layer runs on a :class:`~mtpgo.models.dense.DenseGraph`: the scenes' agents
padded into slots, an adjacency mask of the present agents and their pairwise squared distances, so
attention is a masked softmax over the slots (no scatter/gather over an edge list). The edge attribute is
the squared distance between the two agents; each GAT+ layer turns it into the weight
:math:`w = \exp(-d^2 / b^2)` with its own learnable bandwidth ``b``.

The GAT+ attention is PyG's ``GATv2Conv`` (no self loops, edge dimension 1, heads averaged, no bias)
written densely, with its parameter names and shapes: checkpoints store them as PyG's layer does, and
the tests check the layer against ``GATv2Conv`` on the same weights (``tests/_pyg_reference.py``).
"""

from __future__ import annotations

import functools
import itertools
import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mtpgo.models import native
from mtpgo.models.compiled import Compiled, kernels_apply
from mtpgo.models.dense import DenseGraph, gatv2_scores
from mtpgo.models.onednn import Linear

__all__ = [
    "GNN",
    "NEGATIVE_SLOPE",
    "GATPlus",
    "GATv2Weights",
    "GraphGRUCell",
    "temporal_attention",
]

NEGATIVE_SLOPE = 0.2  # of the GATv2 attention's LeakyReLU (GATv2Conv's default)


def _glorot(weight: Tensor) -> None:
    r"""PyG's ``glorot`` initialisation: uniform in :math:`\pm\sqrt{6 / (n_{-2} + n_{-1})}`."""
    bound = math.sqrt(6.0 / (weight.size(-2) + weight.size(-1)))
    with torch.no_grad():
        weight.uniform_(-bound, bound)


class GATv2Weights(nn.Module):
    r"""The parameters of a GATv2 attention, named, shaped and initialised as PyG's ``GATv2Conv``.

    Names and shapes are those of ``GATv2Conv(bias=False, edge_dim=1)``, and the initial values the
    same draws from the random generator.

    Attributes:
        att: (1, heads, out_channels) attention vectors :math:`a`.
        lin_l, lin_r: source-side :math:`\Theta_l` and target-side :math:`\Theta_r` maps, in_channels
            -> heads * out_channels, no bias.
        lin_edge: :math:`\Theta_e` of the 1-d edge weight, 1 -> heads * out_channels, no bias.
    """

    def __init__(self, in_channels: int, out_channels: int, heads: int = 1) -> None:
        super().__init__()
        self.heads, self.out_channels = heads, out_channels
        self.lin_l = Linear(in_channels, heads * out_channels, bias=False)
        self.lin_r = Linear(in_channels, heads * out_channels, bias=False)
        self.att = nn.Parameter(torch.empty(1, heads, out_channels))
        self.lin_edge = nn.Linear(1, heads * out_channels, bias=False)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Glorot weights (PyG's order: ``lin_l``, ``lin_r``, ``lin_edge``, ``att``)."""
        for weight in (self.lin_l.weight, self.lin_r.weight, self.lin_edge.weight, self.att):
            _glorot(weight)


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
        x (K, in_channels), graph over the K rows -> (K, out_channels).
    """

    def __init__(self, in_channels: int, out_channels: int, heads: int = 1, bandwidth: float = 20.0) -> None:
        super().__init__()
        self.in_channels, self.out_channels, self.heads = in_channels, out_channels, heads
        self.initial_bandwidth = bandwidth
        self.gat = GATv2Weights(in_channels, out_channels, heads)
        self.lin = Linear(in_channels, out_channels, bias=False)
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

    def forward(self, x: Tensor, graph: DenseGraph) -> Tensor:
        r"""The layer over dense padded graphs: every edge of ``graph.mask``, no scatter.

        With :math:`x^l = \Theta_l x`, :math:`x^r = \Theta_r x` in (S, A, heads, C) slots,
        :math:`e_{sij} = x^l_{sj} + x^r_{si} + \Theta_e w_{sij}` and :math:`s_{sij} = a^\top
        \operatorname{LeakyReLU}(e_{sij})`, the attention is PyG's masked softmax over the neighbours j
        of i, :math:`\alpha_{sij} = e^{s_{sij}} / \sum_{j'} e^{s_{sij'}}` (a node without neighbours
        gets zero attention, as in PyG; PyG's 1e-16 in the denominator, which the C++ kernel keeps, is
        below float32's resolution there, as the sum is at least 1), followed by the head mean.

        Args:
            x: (K, in_channels) node features (flat rows).
            graph: S padded graphs over the rows of ``x``.

        Returns:
            (K, out_channels).
        """
        gat = self.gat
        heads, out_ch = gat.heads, gat.out_channels
        # the input gathered into the slots, then mapped: the gather (and its backward's scatter) moves
        # in_channels per slot, not 2 * heads * C (the encoder's stacked steps: 9 against 384)
        xs = x[graph.node]  # (S, A, in_channels)
        x_l = gat.lin_l(xs).view(*graph.node.shape, heads, out_ch)  # (S, A, heads, C)
        x_r = gat.lin_r(xs).view(*graph.node.shape, heads, out_ch)
        # (S, A, A); the bandwidth's factor negated, so that an exported graph folds it into a constant
        weight = torch.exp(graph.sq_dist * -torch.exp(-2.0 * self.log_bandwidth))
        w_edge, att = gat.lin_edge.weight.view(heads, out_ch), gat.att.view(heads, out_ch)
        attend = _native_attention()
        if attend is not None:  # the same formulas in one C++ kernel (mtpgo.models.native)
            agg = attend(x_l, x_r, weight, graph.mask, w_edge, att, NEGATIVE_SLOPE)
        else:
            score = gatv2_scores(x_l, x_r, weight, w_edge, att, NEGATIVE_SLOPE)  # (S, A, A, heads)
            mask = graph.mask[..., None]
            # the softmax over the neighbours; a row without any is all -inf (NaN), and gets zeros
            alpha = torch.softmax(score.masked_fill(~mask, -math.inf), dim=2)
            alpha = torch.where(mask, alpha, torch.zeros((), dtype=alpha.dtype))
            if heads == 1:  # no head axis to average (fewer exported operations)
                agg = alpha[..., 0] @ x_l[:, :, 0]  # (S, A, C); indices: squeeze exports shape checks
            else:
                agg = (alpha.permute(0, 3, 1, 2) @ x_l.permute(0, 2, 1, 3)).mean(1)  # heads averaged
        out: Tensor = self.lin(x) + agg.flatten(0, 1)[graph.slot]
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.in_channels}, {self.out_channels}, heads={self.heads})"


def _native_attention() -> native.AttendOp | None:
    """The C++ attention (:mod:`mtpgo.models.native`) where the compiled kernels apply.

    Where :func:`~mtpgo.models.compiled.kernels_apply`; inside a compiled region if it was loaded
    before (the encoder's input gates run eagerly first).
    """
    return native.attend_op() if kernels_apply() else None


class GNN(nn.Module):
    """A stack of GAT+ layers with ELU in between (``layers`` of them; widths in -> hidden -> out).

    Shapes:
        x (K, in_channels), graph over the K rows -> (K, out_channels).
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

    def forward(self, x: Tensor, graph: DenseGraph) -> Tensor:
        """The layers in turn (ELU between them), shapes as :meth:`GATPlus.forward`."""
        for i, layer in enumerate(self.layers):
            if i:
                x = F.elu(x)
            x = layer(x, graph)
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
        f (N, input_size), h (N, hidden), graph over the N rows -> (N, hidden).
    """

    def __init__(
        self, input_size: int, hidden: int, layers: int = 1, heads: int = 1, bandwidth: float = 20.0
    ) -> None:
        super().__init__()
        self.hidden = hidden
        self.gnn_x = GNN(input_size, 3 * hidden, hidden, layers, heads, bandwidth)
        self.gnn_h = GNN(hidden, 3 * hidden, hidden, layers, heads, bandwidth)
        self.bias = nn.Parameter(torch.zeros(3 * hidden))

    def input_gates(self, f: Tensor, graph: DenseGraph) -> Tensor:
        """``GNN_x(f) + b``, shape (K, 3 * hidden) (``graph`` may stack several steps' rows)."""
        out: Tensor = self.gnn_x(f, graph) + self.bias
        return out

    def step(self, gx: Tensor, h: Tensor, graph: DenseGraph) -> Tensor:
        """Finish the update from precomputed input gates ``gx`` (N, 3 * hidden)."""
        return _gru_update(gx, self.gnn_h(h, graph), h)

    def forward(self, f: Tensor, h: Tensor, graph: DenseGraph) -> Tensor:
        """The new hidden state (N, hidden) from input ``f`` and hidden state ``h``."""
        return self.step(self.input_gates(f, graph), h, graph)


def _gru_update(gx: Tensor, gh: Tensor, h: Tensor) -> Tensor:
    """The GRU equations from the input gates ``gx`` (bias included) and hidden gates ``gh``."""
    xr, xz, xh = gx.chunk(3, dim=-1)
    hr, hz, hh = gh.chunk(3, dim=-1)
    r = torch.sigmoid(xr + hr)
    z = torch.sigmoid(xz + hz)
    cand = torch.tanh(xh + r * hh)
    return (1.0 - z) * cand + z * h


def _attention(query: Tensor, values: Tensor, mask: Tensor, scale: float) -> Tensor:
    score = (values @ query.unsqueeze(-1)).squeeze(-1) * scale  # (N, T)
    score = score.masked_fill(~mask, torch.finfo(score.dtype).min)
    return (torch.softmax(score, dim=-1).unsqueeze(1) @ values).squeeze(1)


@functools.cache
def _attention_kernel(scale: float) -> Compiled[[Tensor, Tensor, Tensor], Tensor]:
    """:func:`_attention` compiled with ``scale`` a constant (not a per-call 0-d tensor input)."""

    def attend(query: Tensor, values: Tensor, mask: Tensor) -> Tensor:
        return _attention(query, values, mask, scale)

    return Compiled(attend, min_numel=4096)  # query of 64 agents


def temporal_attention(query: Tensor, values: Tensor, mask: Tensor, scale: float) -> Tensor:
    """Scaled dot-product attention of every agent over its own time steps, the values as keys.

    The decoder folds its key projection into ``query`` (``Decoder._cell_input``). Compiled where
    :mod:`mtpgo.models.compiled` applies: the per-agent products are (T, C) by (C, 1) matrices, which
    a batched matrix product runs one tiny product at a time (forward and backward).

    Args:
        query: (N, C).
        values: (N, T, C), also the keys.
        mask: (N, T) bool, the steps that may be attended (at least one per agent).
        scale: factor of the logits (``1 / sqrt(C)``).

    Returns:
        (N, C) the attended values.
    """
    if torch.compiler.is_compiling():  # inside a compiled region
        return _attention(query, values, mask, scale)
    return _attention_kernel(scale)(query, values, mask)
