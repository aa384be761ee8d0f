r"""Dense scene graphs: a node batch padded to (B, A) slots, the graphs the GAT+ layers run on.

Every scene of a batch is fully connected (no self loops), so its graph at one time step is a dense
(A, A) mask over the scene's agents. :func:`dense_slots` pads the N nodes of B scenes into B rows of
A = max_b n_b slots once per rollout; a :class:`DenseGraph` is such a padding plus an adjacency mask
and the pairwise squared distances, the input of :meth:`mtpgo.models.network.GATPlus.forward`.
Node-level tensors stay in the flat (N, ...) layout: a layer gathers them into slots with
``node`` and back with ``slot``.

Everything here is plain tensor operations whose sizes follow the inputs' values through traced ops
(``arange`` of a reduced tensor, gathers, one ``scatter_add``, ``argsort``), with no Python branch on
tensor values: :func:`dense_slots` traces and exports to ONNX with dynamic node, scene and agent counts.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

from mtpgo.models.compiled import Compiled, compile_enabled, exporting

__all__ = [
    "DenseGraph",
    "DenseSlots",
    "dense_mask",
    "dense_slots",
    "dense_sq_dist",
    "gatv2_scores",
]


class DenseSlots(NamedTuple):
    """N nodes of B scenes padded into (B, A) slots, A the largest scene.

    Attributes:
        node: (B, A) int64 node of every slot, scene-major and in node order within a scene; padding
            slots hold some valid node (its values are finite, and masked out).
        valid: (B, A) bool, the slot holds a node.
        slot: (N,) int64 flat slot ``b * A + a`` of every node (``node.flatten()[slot]`` is
            ``arange(N)``).
    """

    node: Tensor
    valid: Tensor
    slot: Tensor


class DenseGraph(NamedTuple):
    r"""S padded graphs over the rows of a flat (K, C) node tensor.

    Attributes:
        node: (S, A) int64 row of the node tensor in every slot.
        slot: (K,) int64 flat slot ``s * A + a`` of every row.
        mask: (S, A, A) bool, ``mask[s, i, j]``: edge j -> i (both present, same scene, ``i != j``).
        sq_dist: (S, A, A) squared distance [m^2] between the agents of slots i and j.
    """

    node: Tensor
    slot: Tensor
    mask: Tensor
    sq_dist: Tensor

    def stacked(self, steps: int, nodes: int, mask: Tensor, sq_dist: Tensor) -> DenseGraph:
        """``steps`` copies over a (steps * nodes, C) tensor (row ``t * nodes + i``), one per time step.

        Args:
            steps: number of copies ``T``.
            nodes: rows ``N`` per copy (the length of ``slot``).
            mask: (T, S, A, A) edge mask per step.
            sq_dist: (T, S, A, A) squared distances per step.
        """
        s, a = self.node.shape
        t = torch.arange(steps, device=self.node.device)
        node = (self.node[None] + (t * nodes)[:, None, None]).flatten(0, 1)  # (T * S, A)
        slot = (self.slot[None] + (t * (s * a))[:, None]).flatten()  # (T * N,)
        return DenseGraph(node, slot, mask.flatten(0, 1), sq_dist.flatten(0, 1))


def dense_slots(batch: Tensor) -> DenseSlots:
    """Pad the nodes of a batch into (B, A) slots (``batch`` need not be sorted).

    Scene ids are ``0 .. B - 1`` (PyG's ``batch``); a scene id without nodes gets a row of padding.

    Args:
        batch: (N,) int64 scene index of every node, N >= 1.

    Returns:
        :class:`DenseSlots` with B = ``batch.max() + 1`` and A = the largest scene.
    """
    n = batch.shape[0]
    nodes = torch.arange(n, device=batch.device)
    order = torch.argsort(batch * n + nodes)  # scene-major, node order within a scene (keys unique)
    counts = torch.zeros_like(batch).scatter_add(0, batch, torch.ones_like(batch))  # (N,): n_b at b < B
    first = torch.cumsum(counts, 0) - counts  # sorted position of every scene's first node
    # Tensor ends (not Python ints) keep B and A dynamic when traced.
    scenes = torch.arange(batch.max() + 1, device=batch.device)  # type: ignore[call-overload]  # (B,)
    slots = torch.arange(counts.max(), device=batch.device)  # type: ignore[call-overload]  # (A,)
    valid = slots[None, :] < counts[scenes][:, None]  # (B, A)
    node = order[torch.where(valid, first[scenes][:, None] + slots[None, :], 0)]
    rank = torch.argsort(order) - first[batch]  # position of every node within its scene
    return DenseSlots(node, valid, batch * slots.shape[0] + rank)


def dense_mask(slots: DenseSlots, present: Tensor) -> Tensor:
    """Adjacency of the present agents: ``mask[..., b, i, j]`` = slots i != j both valid and present.

    Args:
        slots: the padding.
        present: (N,) or (N, T) bool presence of every node.

    Returns:
        (B, A, A) bool, or (T, B, A, A) for (N, T) presence.
    """
    pres = present[slots.node] & (slots.valid if present.dim() == 1 else slots.valid[..., None])
    if present.dim() == 2:
        pres = pres.permute(2, 0, 1)  # (T, B, A)
    a = torch.arange(slots.node.shape[1], device=present.device)
    return pres[..., :, None] & pres[..., None, :] & (a[:, None] != a[None, :])


def dense_sq_dist(slots: DenseSlots, pos: Tensor) -> Tensor:
    """Pairwise squared distances within every scene: ``sq[..., b, i, j] = |p_i - p_j|^2``.

    Args:
        slots: the padding.
        pos: (N, 2) or (N, T, 2) positions [m].

    Returns:
        (B, A, A), or (T, B, A, A) for (N, T, 2) positions.
    """
    p = pos[slots.node]  # (B, A, 2) or (B, A, T, 2)
    if pos.dim() == 3:
        p = p.permute(2, 0, 1, 3)  # (T, B, A, 2)
    return (p[..., :, None, :] - p[..., None, :, :]).pow(2).sum(-1)


def gatv2_scores(
    x_l: Tensor, x_r: Tensor, weight: Tensor, w_edge: Tensor, att: Tensor, negative_slope: float
) -> Tensor:
    r"""GATv2 attention logits of every slot pair, per head.

    :math:`s_{ij} = a^\top \operatorname{LeakyReLU}(x^l_j + x^r_i + w_{ij} \theta_e)`.

    The (S, A, A, heads, C) pre-activation is built in place on one fresh tensor. With autograd on
    (and not tracing), a hand-written backward replaces autograd's: the gradients of the edge term and
    of ``att`` become matrix-vector products and the activation's backward one fused op, about half
    the time of autograd's broadcast multiply-and-sum graph. Traced or without gradients, it is plain
    tensor operations (so it exports).

    Args:
        x_l: (S, A, heads, C) source-side features :math:`\Theta_l x` (index j).
        x_r: (S, A, heads, C) target-side features :math:`\Theta_r x` (index i).
        weight: (S, A, A) edge weights :math:`w_{ij}` (``[s, i, j]``).
        w_edge: (heads, C) weights :math:`\theta_e` of the 1-d edge attribute.
        att: (heads, C) attention vectors :math:`a`.
        negative_slope: of the LeakyReLU (positive).

    Returns:
        (S, A, A, heads) logits ``[s, i, j, h]``.
    """
    tracing = exporting()
    if torch.compiler.is_compiling():  # inside a compiled region: inductor fuses the formula
        return _formula_scores(x_l, x_r, weight, w_edge, att, negative_slope)
    needs_grad = any(t.requires_grad for t in (x_l, x_r, weight, w_edge, att)) and torch.is_grad_enabled()
    if not tracing and compile_enabled():
        if needs_grad:
            # torch leaves autograd.Function.apply unannotated
            fused: Tensor = _FusedScores.apply(x_l, x_r, weight, w_edge, att, negative_slope)  # type: ignore[no-untyped-call]
            return fused
        return _kernels(negative_slope)[0](x_l, x_r, weight, w_edge, att)
    if needs_grad and not tracing:
        out: Tensor = _GATv2Scores.apply(x_l, x_r, weight, w_edge, att, negative_slope)  # type: ignore[no-untyped-call]
        return out
    return _scores(x_l, x_r, weight, w_edge, att, negative_slope)[0]


def _formula_scores(
    x_l: Tensor, x_r: Tensor, weight: Tensor, w_edge: Tensor, att: Tensor, negative_slope: float
) -> Tensor:
    """:func:`gatv2_scores` as one expression, for inductor to fuse into one loop over the pairs."""
    e = x_l.unsqueeze(1) + x_r.unsqueeze(2) + weight[..., None, None] * w_edge
    return (F.leaky_relu(e, negative_slope) * att).sum(-1)


def _formula_backward(
    grad: Tensor, x_l: Tensor, x_r: Tensor, weight: Tensor, w_edge: Tensor, att: Tensor, negative_slope: float
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Partial gradients of :func:`_formula_scores`, every reduction over one slot axis.

    With the pre-activation ``e`` recomputed and ``D = 1 (e > 0), negative_slope (else)``, the gradient
    of the pre-activation is ``g D a``. Returns ``sum_i g D`` (S, A_j, heads, C), ``sum_j g D`` and
    ``sum_j g D w`` and ``sum_j g D e`` (S, A_i, heads, C), and the edge-weight gradient (S, A_i, A_j):
    reductions over i or j only keep each scene's block in cache; the caller folds the scene axis.
    """
    e = x_l.unsqueeze(1) + x_r.unsqueeze(2) + weight[..., None, None] * w_edge
    gd = grad[..., None] * torch.where(e > 0, 1.0, negative_slope)
    g_weight = (gd * (att * w_edge)).sum((-1, -2))
    return gd.sum(1), gd.sum(2), (gd * weight[..., None, None]).sum(2), (gd * e).sum(2), g_weight


@functools.cache
def _kernels(negative_slope: float) -> tuple[Compiled[..., Tensor], Compiled[..., tuple[Tensor, ...]]]:
    """The compiled forward and backward for one slope, closed over as a constant.

    A float argument would become a 0-d tensor input, converted on every call.
    """

    def forward(x_l: Tensor, x_r: Tensor, weight: Tensor, w_edge: Tensor, att: Tensor) -> Tensor:
        return _formula_scores(x_l, x_r, weight, w_edge, att, negative_slope)

    def backward(
        grad: Tensor, x_l: Tensor, x_r: Tensor, weight: Tensor, w_edge: Tensor, att: Tensor
    ) -> tuple[Tensor, ...]:
        return _formula_backward(grad, x_l, x_r, weight, w_edge, att, negative_slope)

    # Inductor turns the logits and their gradients into loops over the slot pairs that never write the
    # (S, A, A, heads, C) pre-activation to memory.
    return Compiled(forward, min_numel=8192), Compiled(backward)  # min: ~4 scenes of 10 agents


# Slot pairs per backward chunk: its (pairs, heads, C) buffer stays in cache (64 scenes of 10 agents;
# 3x faster than one pass over the encoder's 15 stacked steps of 128 scenes, 1.3x on one step).
_BACKWARD_PAIRS = 6400


class _FusedScores(torch.autograd.Function):
    """:func:`gatv2_scores` through the compiled kernels (saves only the inputs)."""

    @staticmethod
    def forward(
        ctx: Any, x_l: Tensor, x_r: Tensor, weight: Tensor, w_edge: Tensor, att: Tensor, negative_slope: float
    ) -> Tensor:
        ctx.save_for_backward(x_l, x_r, weight, w_edge, att)
        ctx.negative_slope = negative_slope
        return _kernels(negative_slope)[0](x_l, x_r, weight, w_edge, att)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, ...]:
        x_l, x_r, weight, w_edge, att = ctx.saved_tensors
        grad, backward = grad.contiguous(), _kernels(ctx.negative_slope)[1]
        step = max(1, _BACKWARD_PAIRS // (x_l.shape[1] * x_l.shape[1]))  # graphs per chunk
        chunks = zip(grad.split(step), x_l.split(step), x_r.split(step), weight.split(step), strict=True)
        parts = [backward(g, left, right, w, w_edge, att) for g, left, right, w in chunks]
        by_j, by_i, g_weight = (_cat([p[k] for p in parts]) for k in (0, 1, 4))
        g_edge = att * torch.stack([p[2].sum((0, 1)) for p in parts]).sum(0)  # sums, not concatenations
        g_att = torch.stack([p[3].sum((0, 1)) for p in parts]).sum(0)
        return by_j * att, by_i * att, g_weight, g_edge, g_att, None


def _cat(parts: list[Tensor]) -> Tensor:
    return parts[0] if len(parts) == 1 else torch.cat(parts)


def _scores(
    x_l: Tensor, x_r: Tensor, weight: Tensor, w_edge: Tensor, att: Tensor, negative_slope: float
) -> tuple[Tensor, Tensor]:
    """The logits and the activated (S, A, A, heads, C) tensor."""
    e = x_l.unsqueeze(1) + x_r.unsqueeze(2)  # (S, A_i, A_j, heads, C)
    e.addcmul_(weight.unsqueeze(-1).unsqueeze(-1), w_edge)
    F.leaky_relu_(e, negative_slope)
    heads, channels = att.shape
    if heads == 1:
        # A matrix-vector product, twice as fast as the einsum; no reshapes (they export as shape
        # arithmetic), and a (C, 1) matrix, not a vector: ONNX Runtime's MatMul with a 1-d right
        # operand takes ~20x longer.
        return (e @ att.view(channels, 1)).squeeze(-1), e
    return torch.einsum("sijhc,hc->sijh", e, att), e


class _GATv2Scores(torch.autograd.Function):
    """:func:`gatv2_scores` with a hand-written backward (saves only the activated tensor)."""

    @staticmethod
    def forward(
        ctx: Any, x_l: Tensor, x_r: Tensor, weight: Tensor, w_edge: Tensor, att: Tensor, negative_slope: float
    ) -> Tensor:
        score, act = _scores(x_l, x_r, weight, w_edge, att, negative_slope)
        ctx.save_for_backward(act, weight, w_edge, att)
        ctx.negative_slope = negative_slope
        return score

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, ...]:
        act, weight, w_edge, att = ctx.saved_tensors
        heads, channels = att.shape
        flat_act, flat_grad, flat_w = (
            act.view(-1, heads, channels),
            grad.reshape(-1, heads),
            weight.reshape(-1),
        )
        # d(score)/d(pre-activation): grad * att through the LeakyReLU (sign of act = sign of its input)
        pre = torch.ops.aten.leaky_relu_backward(grad[..., None] * att, act, ctx.negative_slope, True)
        flat_pre = pre.view(-1, heads, channels)
        if heads == 1:
            g_att = (flat_act[:, 0].t() @ flat_grad[:, 0])[None]
            g_weight = flat_pre[:, 0] @ w_edge[0]
            g_edge = (flat_pre[:, 0].t() @ flat_w)[None]
        else:
            g_att = torch.einsum("mhc,mh->hc", flat_act, flat_grad)
            g_weight = torch.einsum("mhc,hc->m", flat_pre, w_edge)
            g_edge = torch.einsum("mhc,m->hc", flat_pre, flat_w)
        return pre.sum(1), pre.sum(2), g_weight.view(weight.shape), g_edge, g_att, None
