r"""Training losses of MTP-GO and the epoch schedule that combines them.

All losses take plain tensors (so they serve training, evaluation and tests alike):

- ``pi`` (N, M) mixture weights, ``mean`` (N, M, H, 2), ``cov`` (N, M, H, 2, 2) from
  :class:`mtpgo.models.predictor.Prediction`; ``kin`` (N, M, H, 7) predicted kinematics;
- ``target`` (N, H, 2) ground-truth positions (``batch.y[..., :2]``), ``target_kin`` (N, H, 7)
  (``batch.y``) and ``mask`` (N, H) bool (``batch.fut_mask``).

The per-step mixture negative log-likelihood is

.. math::
    \ell_{ik} = -\log \sum_{j=1}^{M} \pi_{ij}\, \mathcal{N}(x_{ik} \mid \hat x_{ijk}, P_{ijk}),

evaluated in closed form for 2x2 covariances with a log-sum-exp over components. Masked values are
reduced by :func:`masked_step_sum`: the mean over the agents observed at step ``k``, summed over the
horizon (the paper's sequence loss, averaged over agents).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from mtpgo.models.motion._tensor import wrap_angle

__all__ = [
    "LossSchedule",
    "LossWeights",
    "component_errors",
    "ewta_loss",
    "gaussian_log_prob",
    "kinematics_loss",
    "mahalanobis_2d",
    "masked_step_sum",
    "mixture_nll",
    "mode_loss",
    "nll_loss",
    "training_loss",
    "wrap_angle",
]

_LOG_2PI = math.log(2.0 * math.pi)


def mahalanobis_2d(d: Tensor, cov: Tensor) -> tuple[Tensor, Tensor]:
    r"""Squared Mahalanobis distances and determinants of bivariate normals, closed form.

    Args:
        d: (..., 2) offsets from the means.
        cov: (..., 2, 2) symmetric positive-definite covariances, broadcastable against ``d``.

    Returns:
        (...) :math:`d^\top P^{-1} d` and (...) :math:`|P|`.
    """
    # unbind, not indexing: its backward stacks the entries' gradients in one pass, where each index
    # would zero-fill a full-size gradient and copy its entry in (5 per call in a training step's loss)
    a, b, _, c = cov.flatten(-2).unbind(-1)
    dx, dy = d.unbind(-1)
    det = a * c - b * b
    return (c * dx**2 - 2.0 * b * dx * dy + a * dy**2) / det, det


def gaussian_log_prob(mean: Tensor, cov: Tensor, value: Tensor) -> Tensor:
    r"""Log-density of bivariate normals, closed form.

    .. math::
        \log \mathcal{N}(x \mid \mu, P) = -\log 2\pi - \tfrac12 \log|P| - \tfrac12 \frac{P_{22} d_1^2
        - 2 P_{12} d_1 d_2 + P_{11} d_2^2}{|P|},\quad d = x - \mu.

    Args:
        mean: (..., 2) means.
        cov: (..., 2, 2) symmetric positive-definite covariances.
        value: (..., 2) points, broadcastable against ``mean``.

    Returns:
        (...) log-densities.
    """
    maha, det = mahalanobis_2d(value - mean, cov)
    return -_LOG_2PI - 0.5 * torch.log(det) - 0.5 * maha


def mixture_nll(pi: Tensor, mean: Tensor, cov: Tensor, target: Tensor) -> Tensor:
    """Per-step negative log-likelihood of ``target`` under the Gaussian mixture.

    Args:
        pi: (N, M) mixture weights (rows sum to one, constant over the horizon).
        mean: (N, M, H, 2) component means.
        cov: (N, M, H, 2, 2) component covariances.
        target: (N, H, 2) points.

    Returns:
        (N, H) values of ``-log sum_j pi_j N(target | mean_j, cov_j)``.
    """
    log_comp = gaussian_log_prob(mean, cov, target[:, None])  # (N, M, H)
    log_pi = torch.log(pi.clamp_min(1e-30))[..., None]  # (N, M, 1)
    return -torch.logsumexp(log_pi + log_comp, dim=1)


def masked_step_sum(values: Tensor, mask: Tensor) -> Tensor:
    """Mean over the agents observed at each step, summed over steps.

    Args:
        values: (N, H) per-agent, per-step values (anything at masked positions, even inf/nan).
        mask: (N, H) bool, True where the value counts.

    Returns:
        Scalar ``sum_k (sum_i m_ik v_ik) / max(1, sum_i m_ik)``.
    """
    m = mask.to(values.dtype)
    per_step = torch.where(mask, values, torch.zeros_like(values)).sum(0) / m.sum(0).clamp_min(1.0)
    return per_step.sum()


def nll_loss(pi: Tensor, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """The paper's training loss: mixture NLL summed over the horizon, averaged over agents."""
    return masked_step_sum(mixture_nll(pi, mean, cov, target), mask)


def component_errors(mean: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Average displacement error of every component over the agent's observed future steps.

    Args:
        mean: (N, M, H, 2) component means.
        target: (N, H, 2) ground-truth positions.
        mask: (N, H) bool.

    Returns:
        (N, M) mean L2 error per component (0 for agents without an observed step).
    """
    dist = torch.linalg.vector_norm(mean - target[:, None], dim=-1)  # (N, M, H)
    m = mask[:, None].to(dist.dtype)
    errors: Tensor = (dist * m).sum(-1) / m.sum(-1).clamp_min(1.0)
    return errors


def ewta_loss(mean: Tensor, target: Tensor, mask: Tensor, k: int) -> Tensor:
    """Evolving Winner-Takes-All (Makansi et al., CVPR 2019): mean error of the ``k`` best components.

    Each agent's ``k`` components with the smallest average displacement error (see
    :func:`component_errors`) are pulled towards the ground truth; the others get no gradient. The
    schedule lowers ``k`` from ``M`` to 1 so that components spread out over the modes.

    Args:
        mean: (N, M, H, 2) component means.
        target: (N, H, 2) ground-truth positions.
        mask: (N, H) bool.
        k: number of winners, ``1 <= k <= M``.

    Returns:
        Scalar mean over the winners of the agents with at least one observed step.
    """
    num = mean.shape[1]
    if not 1 <= k <= num:
        raise ValueError(f"EWTA k must lie in [1, {num}], got {k}")
    errors = component_errors(mean, target, mask)  # (N, M)
    winners = torch.topk(errors, k, dim=1, largest=False).values  # (N, k)
    observed = mask.any(1).to(errors.dtype)  # (N,)
    return (winners.mean(1) * observed).sum() / observed.sum().clamp_min(1.0)


def kinematics_loss(kin: Tensor, mean: Tensor, target_kin: Tensor, mask: Tensor) -> Tensor:
    """Extra supervision of speed and yaw on each agent's best component.

    The component with the smallest average displacement error (selection without gradient) is
    supervised on its speed ``hypot(vx, vy)`` [m/s] and yaw ``psi`` [rad], with a smooth-L1 penalty;
    the yaw error is the wrapped difference, so ``psi = pi - e`` and ``-pi + e`` are ``2e`` apart.

    Args:
        kin: (N, M, H, 7) predicted kinematics [x, y, vx, vy, ax, ay, psi].
        mean: (N, M, H, 2) component means (for the selection).
        target_kin: (N, H, 7) ground-truth kinematics.
        mask: (N, H) bool.

    Returns:
        Scalar, reduced like :func:`masked_step_sum` (speed term + yaw term).
    """
    with torch.no_grad():
        best = component_errors(mean, target_kin[..., :2], mask).argmin(1)  # (N,)
    rows = torch.arange(kin.shape[0], device=kin.device)
    k = kin[rows, best]  # (N, H, 7)
    speed = torch.hypot(k[..., 2], k[..., 3])
    speed_gt = torch.hypot(target_kin[..., 2], target_kin[..., 3])
    yaw_err = wrap_angle(k[..., 6] - target_kin[..., 6])
    zero = torch.zeros_like(speed)
    per_step = F.smooth_l1_loss(speed, speed_gt, reduction="none") + F.smooth_l1_loss(
        yaw_err, zero, reduction="none"
    )
    return masked_step_sum(per_step, mask)


def mode_loss(pi: Tensor, mean: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Cross-entropy of the mixture weights against each agent's best component.

    The metrics (ADE, FDE, MR) score the component of largest weight; the NLL alone trains the
    weights towards the components' responsibilities, where a broad component takes weight from a
    closer, narrower one. This term (as in MultiPath, Chai et al., CoRL 2019) names the component
    with the smallest average displacement error (selection without gradient) as the class to
    predict; only the weights get its gradient.

    Args:
        pi: (N, M) mixture weights.
        mean: (N, M, H, 2) component means (for the selection).
        target: (N, H, 2) ground-truth positions.
        mask: (N, H) bool.

    Returns:
        Scalar mean of ``-log pi[best]`` over the agents with at least one observed step.
    """
    with torch.no_grad():
        best = component_errors(mean, target, mask).argmin(1)  # (N,)
    log_pi = torch.log(pi.clamp_min(1e-30))
    nll = -log_pi.gather(1, best[:, None])[:, 0]
    observed = mask.any(1).to(nll.dtype)
    return (nll * observed).sum() / observed.sum().clamp_min(1.0)


@dataclass(frozen=True)
class LossWeights:
    """What to optimise in one epoch (returned by :meth:`LossSchedule.at`).

    Attributes:
        ewta_k: number of EWTA winners, ``None`` when the EWTA term is off.
        ewta_weight: weight of the EWTA term.
        nll_weight: weight of the mixture NLL.
        kinematics_weight: weight of the speed/yaw supervision.
        mode_weight: weight of the mixture weights' cross-entropy against the best component.
        teacher_forcing: probability of feeding ground-truth kinematics to the decoder.
    """

    ewta_k: int | None
    ewta_weight: float
    nll_weight: float
    kinematics_weight: float
    teacher_forcing: float
    mode_weight: float = 0.0


@dataclass(frozen=True)
class LossSchedule:
    """The epoch schedule (after the original MTP-GO training recipe).

    With ``E = epochs``:

    1. epochs ``[0, ewta_epochs)``: EWTA only, ``k`` falling linearly from ``M`` (first epoch) to 1
       (last EWTA epoch), rounded;
    2. epochs ``[ewta_epochs, blend_epochs)``: ``w * EWTA(k=1) + (1 - w) * NLL`` with ``w`` falling
       linearly, ``w = 1 - (e - ewta_epochs + 1) / (blend_epochs - ewta_epochs + 1)`` (strictly between
       0 and 1);
    3. afterwards: NLL only.

    The speed/yaw term (weight ``kinematics_weight``) and the weights' cross-entropy against the best
    component (``mode_weight``, :func:`mode_loss`; 0 in the paper) are added whenever the NLL is on;
    the teacher-forcing probability decays linearly from ``teacher_forcing`` at epoch 0 to 0 at
    ``teacher_forcing_epochs``. Defaults (``None``): ``ewta_epochs = E // 8``, ``blend_epochs = E // 4``,
    ``teacher_forcing_epochs = E // 2``, as in the original.
    """

    epochs: int
    components: int = 8
    ewta_epochs: int | None = None
    blend_epochs: int | None = None
    teacher_forcing: float = 0.0
    teacher_forcing_epochs: int | None = None
    kinematics_weight: float = 0.0
    mode_weight: float = 0.0

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.components < 1:
            raise ValueError(f"epochs and components must be positive, got {self.epochs}, {self.components}")
        if not 0.0 <= self.teacher_forcing <= 1.0:
            raise ValueError(f"teacher_forcing must lie in [0, 1], got {self.teacher_forcing}")
        if self.mode_weight < 0:
            raise ValueError(f"mode_weight must not be negative, got {self.mode_weight}")
        if self.ewta_end > self.blend_end:
            raise ValueError(f"ewta_epochs {self.ewta_end} must not exceed blend_epochs {self.blend_end}")

    @property
    def ewta_end(self) -> int:
        """First epoch after the EWTA-only phase."""
        return self.epochs // 8 if self.ewta_epochs is None else self.ewta_epochs

    @property
    def blend_end(self) -> int:
        """First epoch of the NLL-only phase."""
        return max(self.epochs // 4, self.ewta_end) if self.blend_epochs is None else self.blend_epochs

    def at(self, epoch: int) -> LossWeights:
        """Loss weights of ``epoch`` (0-based)."""
        tf_end = self.epochs // 2 if self.teacher_forcing_epochs is None else self.teacher_forcing_epochs
        tf = self.teacher_forcing * max(0.0, 1.0 - epoch / tf_end) if tf_end > 0 else 0.0
        m, e_w, e_b = self.components, self.ewta_end, self.blend_end
        if epoch < e_w:
            frac = epoch / (e_w - 1) if e_w > 1 else 1.0
            k = max(1, round(m - (m - 1) * frac))
            return LossWeights(k, 1.0, 0.0, 0.0, tf)
        if epoch < e_b:
            w = 1.0 - (epoch - e_w + 1) / (e_b - e_w + 1)
            return LossWeights(1, w, 1.0 - w, self.kinematics_weight, tf, self.mode_weight)
        return LossWeights(None, 0.0, 1.0, self.kinematics_weight, tf, self.mode_weight)


def training_loss(
    pi: Tensor, mean: Tensor, cov: Tensor, kin: Tensor, target_kin: Tensor, mask: Tensor, weights: LossWeights
) -> tuple[Tensor, dict[str, float]]:
    """Combine the terms selected by ``weights``.

    Returns:
        The scalar loss and a dict of the (detached) terms that were computed, for logging.
    """
    target = target_kin[..., :2]
    loss = mean.new_zeros(())
    parts: dict[str, float] = {}
    if weights.ewta_k is not None and weights.ewta_weight > 0:
        term = ewta_loss(mean, target, mask, min(weights.ewta_k, mean.shape[1]))
        loss = loss + weights.ewta_weight * term
        parts["ewta"] = float(term.detach())
    if weights.nll_weight > 0:
        term = nll_loss(pi, mean, cov, target, mask)
        loss = loss + weights.nll_weight * term
        parts["nll"] = float(term.detach())
    if weights.kinematics_weight > 0:
        term = kinematics_loss(kin, mean, target_kin, mask)
        loss = loss + weights.kinematics_weight * term
        parts["kinematics"] = float(term.detach())
    if weights.mode_weight > 0:
        term = mode_loss(pi, mean, target, mask)
        loss = loss + weights.mode_weight * term
        parts["mode"] = float(term.detach())
    return loss, parts
