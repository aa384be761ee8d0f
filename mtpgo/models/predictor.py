r"""The MTP-GO model: graph-GRU encoder, attentive graph-GRU decoder, motion-model rollout with EKF.

For a batch of scenes with N agents in all, T history steps, horizon H and M mixture components:

1. **Encoder.** A graph-GRU runs over the T history graphs (agents present at a step are fully
   connected within their scene). An agent absent at a step keeps its hidden state. The mixture
   weights :math:`\pi = \operatorname{softmax}(W_\pi \operatorname{ELU}(h_T))` are constant over the
   horizon.
2. **Decoder.** A second graph-GRU starts from :math:`h_T`. At step k its input is
   :math:`f_k = \operatorname{LeakyReLU}(W_c [e_k \| c_k])`, with :math:`e_k` an embedding of the M
   components' previous kinematics (:meth:`MotionModel.kinematics`, detached) and :math:`c_k` a
   scaled dot-product attention over the encoder states of the steps at which the agent was observed.
   Its graph holds the agents present at prediction time; the edge distances are those between the
   agents' mixture-mean positions at the previous step. Per component it outputs the motion-model
   input :math:`u` (clamped by HardTanh) and the process noise :math:`(\sigma_1, \sigma_2, \rho)`
   (softplus, softplus, softsign; each from its own output unit).
3. **Rollout.** Per component, :meth:`MotionModel.propagate` takes one solver step and the EKF time
   update from :math:`x_0` (the t0 kinematics) and :math:`P_0 = 10^{-5} I`.

The baselines ``cv``, ``ca``, ``ctrv``, ``ctra`` have no network: M = 1, :math:`\pi = 1`, zero input
and a constant :math:`Q` (``ModelConfig.baseline_noise``), through the same rollout.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Final, NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch_geometric.data import Batch
from typing_extensions import override

from mtpgo.models.calibration import Calibration, apply_calibration
from mtpgo.models.compiled import Compiled
from mtpgo.models.config import ModelConfig
from mtpgo.models.dense import DenseGraph, DenseSlots, dense_mask, dense_slots, dense_sq_dist
from mtpgo.models.ekf import process_noise
from mtpgo.models.motion import MotionModel, motion_model_class
from mtpgo.models.network import GraphGRUCell, temporal_attention
from mtpgo.models.onednn import Linear
from mtpgo.models.solvers import get_solver
from mtpgo.scene import FEATURE_DIM, KINEMATICS

__all__ = ["INITIAL_COVARIANCE", "MTPGO", "Decoder", "Encoder", "Prediction"]

INITIAL_COVARIANCE = 1e-5  # P_0 = 1e-5 I
_NUM_KIN = len(KINEMATICS)


class Prediction(NamedTuple):
    """Model output for N agents, M components, H steps (a tuple of tensors, so it traces/exports).

    Attributes:
        pi: (N, M) mixture weights, rows sum to 1.
        mean: (N, M, H, 2) predicted positions [m] in the scene frame.
        cov: (N, M, H, 2, 2) position covariances [m^2], symmetric positive definite.
        kin: (N, M, H, 7) predicted kinematics ``[x, y, vx, vy, ax, ay, psi]`` (0 where the motion model
            does not define them), for extra supervision.
    """

    pi: Tensor
    mean: Tensor
    cov: Tensor
    kin: Tensor


class Encoder(nn.Module):
    """Graph-GRU over the history; returns every hidden state and the mixture weights.

    Shapes:
        x (N, T, F) scaled features, hist_mask (N, T), pos (N, T, 2) positions [m], slots (the scenes'
        padding, :func:`~mtpgo.models.dense.dense_slots`) -> enc (N, T, hidden), pi (N, M).
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        hid = config.hidden
        self.cell = GraphGRUCell(FEATURE_DIM, hid, config.gnn_layers, config.heads, config.bandwidth)
        self.h0 = nn.Parameter(torch.empty(hid).uniform_(-1e-2, 1e-2))
        self.mixture = Linear(hid, config.components)

    def forward(self, x: Tensor, hist_mask: Tensor, pos: Tensor, slots: DenseSlots) -> tuple[Tensor, Tensor]:
        """``(enc, pi)`` of the history on dense padded scene graphs (shapes in the class docstring)."""
        n, t = hist_mask.shape
        mask, sq = dense_mask(slots, hist_mask), dense_sq_dist(slots, pos)  # (T, B, A, A)
        graph = DenseGraph(slots.node, slots.slot, mask[0], sq[0])
        # The input GNN does not depend on h: run it once on the T graphs stacked (row t * N + i).
        flat = x.transpose(0, 1).reshape(t * n, -1)
        gx = self.cell.input_gates(flat, graph.stacked(t, n, mask, sq)).view(t, n, -1)
        step = _encode_step if _whole_steps(n) else _encode
        return self._recur(
            gx,
            hist_mask,
            lambda i, g, h: step(
                self.cell, g, h, hist_mask[:, i], graph._replace(mask=mask[i], sq_dist=sq[i])
            ),
        )

    def _recur(
        self, gx: Tensor, hist_mask: Tensor, step: Callable[[int, Tensor, Tensor], Tensor]
    ) -> tuple[Tensor, Tensor]:
        """Run ``h = step(i, gx[i], h)`` over the history (``step`` keeps the state of absent agents)."""
        h = self.h0.expand(hist_mask.shape[0], -1)
        states = []
        for i, g in enumerate(gx.unbind(0)):  # unbind: one gradient buffer, not one per step
            h = step(i, g, h)
            states.append(h)
        pi = torch.softmax(self.mixture(F.elu(h)), dim=-1)
        return torch.stack(states, dim=1), pi


class Decoder(nn.Module):
    """One decoder step: embedding + temporal attention -> graph-GRU -> inputs and process noise.

    Shapes (:meth:`step`):
        kin (N, M, 7) scaled previous kinematics, h (N, hidden), enc (N, T, hidden), hist_mask (N, T),
        graph (the scenes' graph of the agents present at t0) -> h (N, hidden),
        u (N, M, 2) unclamped, sigma (N, M, 2), rho (N, M).
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        hid, m = config.hidden, config.components
        self.components = m
        self.att_scale = 1.0 / math.sqrt(hid)
        self.embed = Linear(_NUM_KIN * m, hid)
        self.query = Linear(2 * hid, hid)
        self.key = Linear(hid, hid, bias=False)  # a key bias would drop out of the softmax: none
        self.combine = Linear(2 * hid, hid)
        self.cell = GraphGRUCell(hid, hid, config.gnn_layers, config.heads, config.bandwidth)
        self.trunk = Linear(hid, hid)
        self.head = Linear(hid, 5 * m)  # u1, u2, sigma1, sigma2, rho per component: separate units
        self.dropout = nn.Dropout(config.dropout)
        self.register_load_state_dict_pre_hook(_drop_key_bias)  # type: ignore[no-untyped-call]

    def step(
        self, kin: Tensor, h: Tensor, enc: Tensor, hist_mask: Tensor, graph: DenseGraph
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """One decoder step: ``(h, u, sigma, rho)`` (shapes in the class docstring)."""
        h = self.cell(self._cell_input(kin, h, enc, hist_mask), h, graph)
        return self._outputs(h)

    def _cell_input(self, kin: Tensor, h: Tensor, enc: Tensor, hist_mask: Tensor) -> Tensor:
        """The graph-GRU input ``f`` (N, hidden): embedding and temporal attention.

        The attention's logit of step t is ``key(enc_t) . q = enc_t . (W_k^T q)``: the key projection
        is folded into the query, so the steps attend over ``enc`` itself, and a training step's
        backward accumulates one (N, T, hidden) gradient per decoder step instead of two.
        """
        emb = self.dropout(F.elu(self.embed(kin.flatten(1))))  # (N, hidden)
        query = self.query(torch.cat([emb, h], dim=-1)) @ self.key.weight  # (N, hidden)
        context = temporal_attention(query, enc, hist_mask, self.att_scale)  # (N, hidden)
        return F.leaky_relu(self.combine(torch.cat([emb, context], dim=-1)), 0.2)

    def _outputs(self, h: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``h`` and the unclamped inputs, sigmas and rho from the new hidden state."""
        out = self.head(self.dropout(F.elu(self.trunk(F.elu(h))))).view(-1, 5, self.components)
        u = out[:, 0:2].transpose(1, 2)  # (N, M, 2)
        sigma = F.softplus(out[:, 2:4]).transpose(1, 2)  # (N, M, 2)
        rho = F.softsign(out[:, 4])  # (N, M)
        return h, u, sigma, rho


def _drop_key_bias(_module: nn.Module, state_dict: dict[str, Tensor], prefix: str, *_: object) -> None:
    """Checkpoints written before the decoder's key projection lost its bias still hold it.

    The bias added the same ``b_k . q`` to every step's attention logit, which the softmax removes:
    the checkpoints' predictions do not depend on it.
    """
    state_dict.pop(prefix + "key.bias", None)


class MTPGO(nn.Module):
    """The MTP-GO predictor for one motion model and solver (build it with ``build_model``).

    Args:
        config: the model configuration.

    Attributes:
        config: the configuration it was built from.
        motion: the :class:`~mtpgo.models.motion.MotionModel` (holds the input bounds, and the MLPs of
            the neural ODEs).
        solver: the :class:`~mtpgo.models.solvers.Solver`.
        encoder, decoder: the networks (``None`` for the baselines).
        calibration: the post-hoc :class:`~mtpgo.models.calibration.Calibration` that :meth:`predict`
            applies (identity until one is fitted or loaded from a checkpoint).
    """

    feature_scale: Tensor
    baseline_q: Tensor

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.motion = motion_model_class(config.motion).from_config(config)
        self.solver = get_solver(config.solver, **config.solver_options)
        self.register_buffer("feature_scale", torch.tensor(config.scale, dtype=torch.float32))
        self.encoder: Encoder | None = Encoder(config) if config.learnable else None
        self.decoder: Decoder | None = Decoder(config) if config.learnable else None
        sigma = torch.tensor(config.baseline_noise, dtype=torch.float32)
        self.register_buffer("baseline_q", process_noise(sigma, torch.zeros(())))
        self.calibration = Calibration.identity(config.horizon)

    @override
    def extra_repr(self) -> str:
        return f"model_id={self.config.model_id!r}, components={self.config.components}"

    def forward(self, batch: Batch, teacher_forcing: float = 0.0) -> Prediction:
        """Predict every agent of a PyG batch of scenes (:mod:`mtpgo.scene` layout).

        Args:
            batch: the scenes; ``y``/``fut_mask`` are read only for teacher forcing.
            teacher_forcing: in training mode, the probability (per agent and step) of feeding the
                ground-truth previous kinematics (where observed) to the decoder embedding.
        """
        tf = teacher_forcing if self.training else 0.0
        return self.rollout(
            batch.x,
            batch.hist_mask,
            batch.batch,
            batch.length,
            batch.width,
            y=batch.y if tf > 0 else None,
            fut_mask=batch.fut_mask if tf > 0 else None,
            teacher_forcing=tf,
        )

    def predict(self, batch: Batch, calibrated: bool = True) -> Prediction:
        """The prediction users get: :meth:`forward` in eval mode, then :meth:`calibrate`.

        With ``calibrated`` false: the raw mixture the network outputs.
        """
        self.eval()
        pred = self(batch)
        return self.calibrate(pred) if calibrated else pred

    def calibrate(self, pred: Prediction) -> Prediction:
        """``pred`` with :attr:`calibration` applied to its weights and covariances (means unchanged)."""
        pi, cov = apply_calibration(self.calibration, pred.pi, pred.cov)
        return pred._replace(pi=pi, cov=cov)

    def rollout(
        self,
        x: Tensor,
        hist_mask: Tensor,
        batch: Tensor,
        length: Tensor,
        width: Tensor,
        y: Tensor | None = None,
        fut_mask: Tensor | None = None,
        teacher_forcing: float = 0.0,
    ) -> Prediction:
        """Tensor-only entry point (what ``forward`` calls and what exporters trace).

        Args:
            x: (N, T, 9) history features; ``x[:, -1, :7]`` is the t0 kinematics.
            hist_mask: (N, T) bool; ``hist_mask[:, -1]`` all True.
            batch: (N,) int64 scene index.
            length: (N,) vehicle length [m].
            width: (N,) vehicle width [m].
            y: (N, H, 7) ground truth, only for teacher forcing.
            fut_mask: (N, H) bool, the observed steps of ``y``.
            teacher_forcing: probability of feeding ``y`` to the decoder (``y`` required if > 0).

        Returns:
            :class:`Prediction`.

        Raises:
            ValueError: ``x`` has another history length than the config, or teacher forcing lacks
                ``y``/``fut_mask``.
        """
        if x.shape[1] != self.config.num_history:
            raise ValueError(
                f"{self.config.model_id} expects {self.config.num_history} history steps, got x of shape "
                f"{tuple(x.shape)}"
            )
        if teacher_forcing > 0 and (y is None or fut_mask is None):
            raise ValueError(f"teacher_forcing={teacher_forcing} needs y and fut_mask")
        cfg, motion = self.config, self.motion
        n, m, s = x.shape[0], cfg.components, motion.num_states
        kin0 = x[:, -1, :_NUM_KIN]  # (N, 7)
        static = motion.static_params(length, width, kin0)[:, None, :]  # (N, 1, P)
        state = motion.initial_state(kin0, static[:, 0])[:, None, :].expand(n, m, s)
        cov = (INITIAL_COVARIANCE * torch.eye(s, dtype=x.dtype, device=x.device)).expand(n, m, s, s)
        means, covs, kins = [], [], []
        motion.prepare(self.solver, cfg.dt)

        def keep(mean: Tensor, pos_cov: Tensor, kin: Tensor) -> None:
            means.append(mean)
            covs.append(pos_cov)
            kins.append(kin)

        if self.encoder is None or self.decoder is None:  # baselines: fixed inputs and noise
            pi = x.new_ones(n, 1)
            u, q = x.new_zeros(n, 1, 2), self.baseline_q.expand(n, 1, 2, 2)
            for _ in range(cfg.horizon):
                state, cov = motion.propagate(state, cov, u, q, static, self.solver, cfg.dt, cfg.jacobian)
                keep(*_position_moments(motion, state, cov), motion.kinematics(state, static))
        else:
            slots = dense_slots(batch)
            enc, pi = self.encoder(x / self.feature_scale.to(x.dtype), hist_mask, x[..., :2], slots)
            graph = DenseGraph(slots.node, slots.slot, dense_mask(slots, hist_mask[:, -1]), x.new_empty(0))
            h = enc[:, -1]
            offset = motion.input_offset(kin0) if cfg.input_offset else None  # (N, 2) or None
            kin_in = kin0[:, None, :].expand(n, m, _NUM_KIN)
            weights = pi.detach()[:, :, None]
            # adaptive solvers have data-dependent control flow, torch.func Jacobians do not compile
            whole = _whole_steps(n) and self.solver.exportable and cfg.jacobian == "closed"
            decode = _decode_step if whole else _decode
            for k in range(cfg.horizon):
                h, state, cov, kin, mean, pos_cov = decode(
                    self, kin_in, h, state, cov, weights, enc, hist_mask, slots, graph, static, offset
                )
                keep(mean, pos_cov, kin)
                kin_in = kin.detach()
                if y is not None and fut_mask is not None and teacher_forcing > 0:
                    use = fut_mask[:, k] & (torch.rand(n, device=x.device) < teacher_forcing)
                    kin_in = torch.where(use[:, None, None], y[:, None, k], kin_in)
        return Prediction(
            pi=pi, mean=torch.stack(means, dim=2), cov=torch.stack(covs, dim=2), kin=torch.stack(kins, dim=2)
        )


def _encode(cell: GraphGRUCell, gx: Tensor, h: Tensor, present: Tensor, graph: DenseGraph) -> Tensor:
    """One encoder step; agents absent at it (``present`` false) keep their state."""
    return torch.where(present[:, None], cell.step(gx, h, graph), h)


def _decode(
    model: MTPGO,
    kin_in: Tensor,
    h: Tensor,
    state: Tensor,
    cov: Tensor,
    weights: Tensor,
    enc: Tensor,
    hist_mask: Tensor,
    slots: DenseSlots,
    graph: DenseGraph,
    static: Tensor,
    offset: Tensor | None,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """One decoder step and rollout step: ``(h, state, cov, kin)`` after it and its position moments."""
    cfg, motion, dec = model.config, model.motion, model.decoder
    assert dec is not None
    scale = model.feature_scale.to(kin_in.dtype)[:_NUM_KIN]
    pos = (weights * kin_in[..., :2]).sum(1)  # (N, 2) mixture-mean position
    g = graph._replace(sq_dist=dense_sq_dist(slots, pos))
    h, u, sigma, rho = dec.step(kin_in / scale, h, enc, hist_mask, g)
    if cfg.scale_inputs:
        u = u * motion.bounds.to(u.dtype)
    if offset is not None:
        u = u + offset[:, None, :]
    state, cov = motion.propagate(
        state, cov, motion.clamp(u), process_noise(sigma, rho), static, model.solver, cfg.dt, cfg.jacobian
    )
    return h, state, cov, motion.kinematics(state, static), *_position_moments(motion, state, cov)


def _position_moments(motion: MotionModel, state: Tensor, cov: Tensor) -> tuple[Tensor, Tensor]:
    """The position means (..., 2) and covariances (..., 2, 2) of a rollout step.

    Inside a compiled step they are copies, outputs of their own, so the step's fused backward adds
    their gradients into the state's and the covariance's; views of those outputs would each cost a
    slice backward per step outside it (a zero-filled full-size tensor and a copy). Elsewhere
    (eager steps, the baselines, tracing for export) a copy would gain nothing: views.
    """
    mean, pos_cov = motion.positions(state), cov[..., :2, :2]
    if torch.compiler.is_compiling():
        return mean.clone(), pos_cov.clone()
    return mean, pos_cov


# Each step runs as one compiled graph (the GAT+ cell, the heads, the solver step with its Jacobian
# and the EKF update; with gradients, inductor's backward of it too): a few fused loops instead of
# hundreds of small operations per step, and the C++ wrapper calls the generated kernels without a
# Python frame each. Large batches keep the compiled kernels of the single operations: a step of ~4600
# agents was 7 % slower compiled whole (docs/speed.md).
_STEP_OPTIONS: Final[dict[str, str | int | bool]] = {"cpp_wrapper": True}
_encode_step = Compiled(_encode, options=_STEP_OPTIONS)
_decode_step = Compiled(_decode, options=_STEP_OPTIONS)


# one step faster compiled whole: inference 9 agents 2x, 1150 agents 1.2x; a training step at batch 32
# (~290 agents) 1.4x, at batch 128 1.2x
WHOLE_STEP_MAX_NODES: Final[int] = 2048


def _whole_steps(nodes: int) -> bool:
    return nodes <= WHOLE_STEP_MAX_NODES
