r"""Evaluation metrics of the paper (section VII-C), per agent and streamed over a data loader.

For one agent with ground-truth positions :math:`x_k`, :math:`k = 1..H`, the L2 metrics use the
component with the largest weight, :math:`j^* = \arg\max_j \pi_j`, with mean :math:`\hat x_k`:

.. math::
    \mathrm{ADE} = \frac{1}{|K|}\sum_{k \in K} \|\hat x_k - x_k\|, \qquad
    \mathrm{FDE} = \|\hat x_H - x_H\|, \qquad \mathrm{MR} = [\mathrm{FDE} > 2\,\mathrm{m}],

.. math::
    \mathrm{APDE} = \frac{1}{|K|}\sum_{k \in K} \min_{i \in K} \|\hat x_k - x_i\|, \qquad
    \mathrm{ANLL} = \frac{1}{|K|}\sum_{k \in K} \ell_k, \qquad \mathrm{FNLL} = \ell_H,

with :math:`\ell_k` the mixture NLL (:func:`mtpgo.models.losses.mixture_nll`) and :math:`K` the set of
future steps at which the agent is observed (``fut_mask``). Every metric is then averaged over agents.

**Agents that leave the scene before 5 s** (incomplete futures): ADE, APDE and ANLL average over the
steps in :math:`K` (an agent counts once, with equal weight, if :math:`K` is not empty); FDE, MR and FNLL
are defined at 5 s, so they are averaged only over the agents observed at the final step ``H``. Agents
with no observed future step count in no metric. :class:`MetricAccumulator` reports both counts
(``agents``, ``final_agents``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Final

import torch
from torch import Tensor

from mtpgo.models.losses import mixture_nll

if TYPE_CHECKING:
    from torch_geometric.data import Batch

    from mtpgo.models.predictor import Prediction

__all__ = ["METRICS", "MISS_THRESHOLD", "AgentMetrics", "MetricAccumulator", "agent_metrics"]

MISS_THRESHOLD: Final[float] = 2.0  # [m]
METRICS: Final[tuple[str, ...]] = ("ade", "fde", "mr", "apde", "anll", "fnll")
_STEP_METRICS: Final[tuple[str, ...]] = ("ade", "apde", "anll")  # averaged over agents with any step
_FINAL_METRICS: Final[tuple[str, ...]] = ("fde", "mr", "fnll")  # over agents observed at step H


@dataclass(frozen=True)
class AgentMetrics:
    """Per-agent metric values, shape (N,) each; entries outside the masks are 0.

    Attributes:
        ade, apde, anll: valid where ``observed``.
        fde, mr, fnll: valid where ``final`` (``mr`` is 0/1).
        observed: (N,) bool, agent observed at one future step at least.
        final: (N,) bool, agent observed at the last step.
    """

    ade: Tensor
    fde: Tensor
    mr: Tensor
    apde: Tensor
    anll: Tensor
    fnll: Tensor
    observed: Tensor
    final: Tensor


def agent_metrics(pi: Tensor, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor) -> AgentMetrics:
    """Compute every metric for every agent.

    Args:
        pi: (N, M) mixture weights.
        mean: (N, M, H, 2) component means.
        cov: (N, M, H, 2, 2) component covariances.
        target: (N, H, 2) ground-truth positions (anything where ``mask`` is False).
        mask: (N, H) bool, agent observed at that future step.

    Returns:
        :class:`AgentMetrics`.
    """
    n = pi.shape[0]
    best = mean[torch.arange(n, device=mean.device), pi.argmax(1)]  # (N, H, 2)
    m = mask.to(mean.dtype)
    count = m.sum(1).clamp_min(1.0)
    observed, final = mask.any(1), mask[:, -1]

    err = torch.linalg.vector_norm(best - target, dim=-1)  # (N, H)
    ade = (err * m).sum(1) / count
    fde = torch.where(final, err[:, -1], torch.zeros_like(ade))
    mr = ((fde > MISS_THRESHOLD) & final).to(mean.dtype)

    pair = torch.cdist(best, target)  # (N, H pred, H true)
    pair = pair.masked_fill(~mask[:, None, :], float("inf"))
    path = pair.min(-1).values  # (N, H)
    apde = torch.where(mask, path, torch.zeros_like(path)).sum(1) / count

    nll = mixture_nll(pi, mean, cov, target)  # (N, H)
    anll = torch.where(mask, nll, torch.zeros_like(nll)).sum(1) / count
    fnll = torch.where(final, nll[:, -1], torch.zeros_like(anll))
    zero = torch.zeros_like(ade)
    return AgentMetrics(
        ade=torch.where(observed, ade, zero),
        fde=fde,
        mr=mr,
        apde=torch.where(observed, apde, zero),
        anll=torch.where(observed, anll, zero),
        fnll=fnll,
        observed=observed,
        final=final,
    )


class MetricAccumulator:
    """Streaming average of the metrics over many batches (float64 sums).

    Example:
        >>> acc = MetricAccumulator()
        >>> for batch in loader:  # doctest: +SKIP
        ...     acc.update_prediction(model(batch), batch)
        >>> acc.compute()  # doctest: +SKIP
        {'ade': ..., 'fde': ..., 'mr': ..., 'apde': ..., 'anll': ..., 'fnll': ..., 'agents': ...}
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget everything accumulated so far."""
        self._sums = dict.fromkeys(METRICS, 0.0)
        self.agents = 0
        self.final_agents = 0

    @torch.no_grad()
    def update(
        self,
        pi: Tensor,
        mean: Tensor,
        cov: Tensor,
        target: Tensor,
        mask: Tensor,
        agent_mask: Tensor | None = None,
    ) -> None:
        """Add one batch (shapes as :func:`agent_metrics`).

        Args:
            pi: (N, M) mixture weights.
            mean: (N, M, H, 2) component means.
            cov: (N, M, H, 2, 2) component covariances.
            target: (N, H, 2) ground-truth positions.
            mask: (N, H) bool, agent observed at that future step.
            agent_mask: optional (N,) bool selecting the agents to count (e.g. ``batch.is_target``).
        """
        if agent_mask is not None:
            mask = mask & agent_mask[:, None]
        am = agent_metrics(pi, mean, cov, target, mask)
        for name in METRICS:
            self._sums[name] += float(getattr(am, name).double().sum())
        self.agents += int(am.observed.sum())
        self.final_agents += int(am.final.sum())

    def update_prediction(self, pred: Prediction, batch: Batch, agent_mask: Tensor | None = None) -> None:
        """Add a :class:`~mtpgo.models.predictor.Prediction` against a PyG batch (``y``, ``fut_mask``)."""
        self.update(pred.pi, pred.mean, pred.cov, batch.y[..., :2], batch.fut_mask, agent_mask)

    def compute(self) -> dict[str, float]:
        """Averages so far, plus the counts ``agents`` and ``final_agents``; NaN where nothing counted."""
        out: dict[str, float] = {}
        for name in METRICS:
            count = self.agents if name in _STEP_METRICS else self.final_agents
            out[name] = self._sums[name] / count if count else float("nan")
        out["agents"] = float(self.agents)
        out["final_agents"] = float(self.final_agents)
        return out
