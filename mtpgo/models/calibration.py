r"""Post-hoc calibration of a model's mixture: a covariance scale per horizon step and a weight temperature.

For a prediction with weights :math:`\pi`, means :math:`\mu_{jk}` and covariances :math:`P_{jk}`
(component j, step k), the calibrated mixture is

.. math::
    \pi'_j = \operatorname{softmax}_j(\log \pi_j / T), \qquad \mu'_{jk} = \mu_{jk}, \qquad
    P'_{jk} = s_k P_{jk},

with a temperature :math:`T > 0` and variance scales :math:`s_k > 0`. The means are never touched and
the temperature keeps the order of the weights, so the top component, and with it ADE, FDE and MR,
are the same before and after.

:func:`fit_calibration` fits :math:`(T, s_1..s_H)` on one split (the validation split after training)
by minimising the ANLL (:mod:`mtpgo.models.metrics`'s definition) of the raw predictions with L-BFGS
over :math:`\log s_k` and :math:`\log T = \log(T_{max}) \tanh(\theta)`, starting at the identity;
if the optimum is not better than the identity, the identity is kept. :math:`T` stays within
:math:`[1/T_{max}, T_{max}]` (:data:`MAX_TEMPERATURE`): an unbounded fit of a weak model drives
:math:`T` to :math:`10^7`, where float32 weights tie and the top component (so the ADE) could change.

A checkpoint stores the result (:meth:`Calibration.to_dict`, plain types, versioned); a checkpoint
without it loads with :meth:`Calibration.identity`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Final

import torch
from torch import Tensor

from mtpgo.models.losses import mixture_nll

__all__ = [
    "CALIBRATION_METHOD",
    "CALIBRATION_VERSION",
    "MAX_TEMPERATURE",
    "Calibration",
    "apply_calibration",
    "fit_calibration",
]

CALIBRATION_VERSION: Final[int] = 1
CALIBRATION_METHOD: Final[str] = "per-step covariance scale + mixture-weight temperature, min ANLL (L-BFGS)"
MAX_TEMPERATURE: Final[float] = 10.0
MAX_FIT_AGENTS: Final[int] = 16384  # agents the fit sees at most (evenly spread)


@dataclass(frozen=True)
class Calibration:
    """A fitted (or identity) calibration; ``method == "identity"`` means nothing was fitted.

    Attributes:
        cov_scale: variance multiplier :math:`s_k` per horizon step (H values, all > 0).
        temperature: :math:`T` of the mixture weights (> 0).
        method: how it was fitted (:data:`CALIBRATION_METHOD`) or ``"identity"``.
        fitted_on: plain facts about the fit (split, scenes, agents, ANLL before/after, ...).
        coverage: plain coverage before/after on ``fitted_on``'s split (filled by the fitting code).
    """

    cov_scale: tuple[float, ...]
    temperature: float = 1.0
    method: str = "identity"
    fitted_on: dict[str, Any] = field(default_factory=dict)
    coverage: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.cov_scale:
            raise ValueError("calibration: cov_scale needs one value per horizon step, got none")
        bad = [s for s in self.cov_scale if not (math.isfinite(s) and s > 0)]
        if bad:
            raise ValueError(f"calibration: cov_scale values must be finite and > 0, got {bad[:3]}")
        if not (math.isfinite(self.temperature) and self.temperature > 0):
            raise ValueError(f"calibration: temperature must be finite and > 0, got {self.temperature!r}")

    @classmethod
    def identity(cls, horizon: int) -> Calibration:
        """The calibration that changes nothing (what checkpoints without one load with)."""
        return cls(cov_scale=(1.0,) * horizon)

    @property
    def fitted(self) -> bool:
        """Whether this is a fitted calibration (not the identity placeholder)."""
        return self.method != "identity"

    def to_dict(self) -> dict[str, Any]:
        """Plain-typed form stored in checkpoints and sidecars."""
        return {
            "version": CALIBRATION_VERSION,
            "method": self.method,
            "temperature": float(self.temperature),
            "cov_scale": [float(s) for s in self.cov_scale],
            "fitted_on": dict(self.fitted_on),
            "coverage": dict(self.coverage),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], horizon: int) -> Calibration:
        """Read :meth:`to_dict`'s form back.

        Raises:
            ValueError: another version, or a ``cov_scale`` that does not have ``horizon`` values.
        """
        if data.get("version") != CALIBRATION_VERSION:
            raise ValueError(
                f"calibration version {data.get('version')!r}, this mtpgo reads {CALIBRATION_VERSION}"
            )
        scale = tuple(float(s) for s in data.get("cov_scale", ()))
        if len(scale) != horizon:
            raise ValueError(f"calibration has {len(scale)} cov_scale values, the model {horizon} steps")
        return cls(
            cov_scale=scale,
            temperature=float(data.get("temperature", 1.0)),
            method=str(data.get("method", "identity")),
            fitted_on=dict(data.get("fitted_on") or {}),
            coverage=dict(data.get("coverage") or {}),
        )


def _apply(pi: Tensor, cov: Tensor, log_t: Tensor, log_s: Tensor) -> tuple[Tensor, Tensor]:
    pi = torch.softmax(torch.log(pi.clamp_min(1e-30)) / log_t.exp(), dim=-1)
    return pi, cov * log_s.exp()[:, None, None]


def apply_calibration(calibration: Calibration, pi: Tensor, cov: Tensor) -> tuple[Tensor, Tensor]:
    """The calibrated ``(pi, cov)`` of a prediction (pi (N, M), cov (N, M, H, 2, 2)); means stay as they are.

    Raises:
        ValueError: ``cov`` has another horizon than the calibration.
    """
    if cov.shape[-3] != len(calibration.cov_scale):
        raise ValueError(f"calibration has {len(calibration.cov_scale)} steps, cov has {cov.shape[-3]}")
    if not calibration.fitted:
        return pi, cov
    log_t = torch.tensor(math.log(calibration.temperature), dtype=pi.dtype)
    log_s = torch.log(torch.tensor(calibration.cov_scale, dtype=cov.dtype))
    return _apply(pi, cov, log_t, log_s)


def _anll(pi: Tensor, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """ANLL: mean NLL over each agent's observed steps, then over agents (float64 inputs)."""
    nll = torch.where(mask, mixture_nll(pi, mean, cov, target), torch.zeros((), dtype=cov.dtype))
    return (nll.sum(1) / mask.sum(1).clamp_min(1)).mean()


def fit_calibration(
    predictions: Iterable[tuple[Tensor, Tensor, Tensor, Tensor, Tensor]],
    facts: Mapping[str, Any] | None = None,
    iterations: int = 100,
    max_agents: int | None = MAX_FIT_AGENTS,
) -> Calibration:
    """Fit :math:`T` and :math:`s_k` by minimising the ANLL of raw predictions (see the module docstring).

    Args:
        predictions: batches ``(pi, mean, cov, target, mask)`` shaped as
            :func:`mtpgo.models.metrics.agent_metrics`'s arguments (agents with no observed step are
            dropped).
        facts: plain data recorded in ``fitted_on`` (e.g. the split and its size).
        iterations: L-BFGS iterations at most.
        max_agents: fit on at most this many agents, evenly spread over the given order (``None``:
            all). Each L-BFGS evaluation is a mixture NLL and its gradient over every agent, step and
            component, and 26 parameters need far fewer agents than a corpus's validation split holds.

    Raises:
        ValueError: no agent has an observed future step.
    """
    parts = [tuple(t.detach().double() if t.is_floating_point() else t for t in p) for p in predictions]
    keep = [p[4].any(1) for p in parts]
    pi, mean, cov, target, mask = (
        torch.cat([p[i][k] for p, k in zip(parts, keep, strict=True)]) for i in range(5)
    )
    if pi.shape[0] == 0:
        raise ValueError("fit_calibration: no agent with an observed future step")
    total = pi.shape[0]
    if max_agents is not None and total > max_agents:
        pick = torch.linspace(0, total - 1, max_agents, dtype=torch.float64).round().long()
        pi, mean, cov, target, mask = (t[pick] for t in (pi, mean, cov, target, mask))
    horizon = cov.shape[2]
    theta = torch.zeros((), dtype=torch.float64, requires_grad=True)
    t_max = math.log(MAX_TEMPERATURE)
    log_s = torch.zeros(horizon, dtype=torch.float64, requires_grad=True)
    with torch.no_grad():
        before = float(_anll(pi, mean, cov, target, mask))
    opt = torch.optim.LBFGS([theta, log_s], lr=0.5, max_iter=iterations, line_search_fn="strong_wolfe")

    def closure() -> Tensor:
        opt.zero_grad()
        p, c = _apply(pi, cov, t_max * torch.tanh(theta), log_s)
        loss = _anll(p, mean, c, target, mask)
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        log_t = t_max * torch.tanh(theta)
        p, c = _apply(pi, cov, log_t, log_s)
        after = float(_anll(p, mean, c, target, mask))
    record = {**dict(facts or {}), "agents": int(total), "agents_fitted": int(pi.shape[0])}
    record["anll_before"] = before
    if not (math.isfinite(after) and after < before):
        return Calibration(
            cov_scale=(1.0,) * horizon, method="identity", fitted_on=record | {"anll_after": before}
        )
    return Calibration(
        cov_scale=tuple(float(v) for v in log_s.detach().exp()),
        temperature=float(log_t.detach().exp()),
        method=CALIBRATION_METHOD,
        fitted_on=record | {"anll_after": after},
    )
