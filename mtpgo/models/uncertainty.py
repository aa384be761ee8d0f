r"""Uncertainty metrics: region coverage, multi-modal displacement errors and mode calibration.

Per agent i and observed future step k (``fut_mask``), with mixture :math:`p_{ik}` and truth :math:`x_{ik}`:

* **HPD coverage.** The highest-density-region level of the truth,
  :math:`\lambda_{ik} = P_{X \sim p_{ik}}\big(p_{ik}(X) > p_{ik}(x_{ik})\big)`: the truth lies in the
  :math:`\alpha` HPD region iff :math:`\lambda_{ik} \le \alpha`. For one component it is exact,
  :math:`\lambda = 1 - e^{-d^2/2}` (d the Mahalanobis distance); for a mixture it is estimated by
  seeded Monte Carlo: :data:`HPD_SAMPLES` draws from :math:`p_{ik}` per agent (a component by its
  weight, then a Gaussian draw; the same draws for every step of the agent) from a
  ``torch.Generator`` seeded with :data:`HPD_SEED` when the accumulator is created, so a rerun over the
  same batches gives the same numbers. ``hpd_coverage[k][l]`` is the share of agents observed at step
  k with :math:`\lambda_{ik} \le` ``levels[l]``; a calibrated model has coverage = level. With
  ``coverage_fraction`` < 1 the coverages are estimated on a seeded Bernoulli sample of the agents
  (the same agents for two accumulators fed the same batches); the other metrics use every agent.
* **Top component's coverage.** The same with the exact level of the largest-weight component alone.
* **minADE_k / minFDE_k** (k = 1, 6, 8; all components if the model has fewer), the Argoverse 2
  convention: among the k largest-weight components, minFDE_k is the smallest final error and minADE_k
  the ADE of that component (agents observed at the last step); an agent not observed at the last step
  counts in minADE_k with its smallest ADE. **Brier-minFDE** (k = 6): minFDE_6 plus
  :math:`(1 - p)^2`, p the weight of that component renormalised over the six.
* **Mode calibration.** The top weight :math:`\max_j \pi_j` against whether the top component is the
  closest (smallest ADE over the observed steps): a reliability curve in :data:`ECE_BINS` equal bins
  and the expected calibration error :math:`\sum_b \frac{n_b}{n} |\mathrm{acc}_b - \mathrm{conf}_b|`.
"""

from __future__ import annotations

import math
from typing import Any, Final

import torch
from torch import Tensor

__all__ = [
    "COVERAGE_LEVELS",
    "COVERAGE_SCENES",
    "ECE_BINS",
    "HPD_SAMPLES",
    "HPD_SEED",
    "MIN_K",
    "UncertaintyAccumulator",
    "coverage_fraction",
    "coverage_summary",
    "hpd_levels",
]

# scenes whose agents the coverage of an evaluation is estimated on (a seeded share of larger sets):
# the mixture's Monte Carlo HPD levels cost about 40 ms per agent on one core
COVERAGE_SCENES: Final[int] = 2000
COVERAGE_LEVELS: Final[tuple[float, ...]] = (*(round(0.05 * i, 2) for i in range(1, 20)), 0.99)
HPD_SAMPLES: Final[int] = 256
HPD_SEED: Final[int] = 0
MIN_K: Final[tuple[int, ...]] = (1, 6, 8)
BRIER_K: Final[int] = 6
ECE_BINS: Final[int] = 10
COVERAGE_SUMMARY: Final[tuple[str, ...]] = ("hpd50", "hpd90", "hpd95", "top50", "top90", "top95")
_LOG_2PI: Final[float] = math.log(2.0 * math.pi)
_CHUNK: Final[int] = 64  # agents per Monte Carlo chunk: (64, M, H, S) densities at a time


def _gauss_level(mean: Tensor, cov: Tensor, value: Tensor) -> Tensor:
    """Exact HPD level of ``value`` under one bivariate normal: 1 - exp(-d^2 / 2)."""
    d = value - mean
    a, b, c = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    maha = (c * d[..., 0] ** 2 - 2.0 * b * d[..., 0] * d[..., 1] + a * d[..., 1] ** 2) / (a * c - b * b)
    return -torch.expm1(-0.5 * maha)


def hpd_levels(
    pi: Tensor,
    mean: Tensor,
    cov: Tensor,
    target: Tensor,
    generator: torch.Generator,
    samples: int = HPD_SAMPLES,
) -> Tensor:
    """HPD level of ``target`` (N, H, 2) under each agent's mixture per step: (N, H) in [0, 1].

    Exact for M = 1, else the seeded Monte Carlo of the module docstring (``samples`` draws per agent).
    """
    if pi.shape[1] == 1:
        return _gauss_level(mean[:, 0], cov[:, 0], target)
    out = []
    for lo in range(0, pi.shape[0], _CHUNK):
        sl = slice(lo, lo + _CHUNK)
        out.append(_mc_levels(pi[sl], mean[sl], cov[sl], target[sl], generator, samples))
    return torch.cat(out)


def coverage_fraction(scenes: int) -> float:
    """The share of agents whose coverage an evaluation over ``scenes`` scenes estimates."""
    return 1.0 if scenes <= COVERAGE_SCENES else COVERAGE_SCENES / scenes


def coverage_summary(uncertainty: dict[str, Any]) -> dict[str, float]:
    """The pooled coverages (:data:`COVERAGE_SUMMARY`) of an :meth:`UncertaintyAccumulator.compute` result."""
    return {k: float(uncertainty[k]) for k in COVERAGE_SUMMARY if k in uncertainty}


def _mc_levels(
    pi: Tensor, mean: Tensor, cov: Tensor, target: Tensor, generator: torch.Generator, samples: int
) -> Tensor:
    r""":func:`hpd_levels` of one chunk of agents: draws, then every component's density at each draw.

    Each component's log density (log weight included) is a quadratic form in the point,
    :math:`w \cdot (x^2, xy, y^2, x, y, 1)`, so all of them at all draws (and the truth) are one batched
    product of (M, 6) coefficients and (6, S + 1) features per agent and step: one product instead of a
    dozen (n, M, H, S) element-wise passes. The coefficients are computed in float64 about the mixture's
    mean (small coordinates, so that float32 features lose nothing a comparison would feel); the
    product and the densities run in float32 (they only feed comparisons).
    """
    n, m, h = mean.shape[:3]
    cov64 = cov.double()
    a, b, c = cov64[..., 0, 0], cov64[..., 0, 1], cov64[..., 1, 1]  # (n, M, H)
    det = a * c - b * b
    log_norm = -_LOG_2PI - 0.5 * torch.log(det) + torch.log(pi.double().clamp_min(1e-300))[..., None]
    i11, i12, i22 = c / det, -b / det, a / det
    l11 = a.sqrt()
    l21 = b / l11
    l22 = (c - l21 * l21).clamp_min(0).sqrt()
    comp = torch.multinomial(pi.double(), samples, replacement=True, generator=generator)  # (n, S)
    z = torch.randn(n, samples, 2, generator=generator, dtype=torch.float64)
    rows = torch.arange(n)[:, None]

    def pick(t: Tensor) -> Tensor:  # (n, M, H) -> (n, H, S) at the drawn components
        return t[rows, comp].transpose(1, 2)

    mu64 = mean.double()
    centre = (pi.double()[..., None, None] * mu64).sum(1)  # (n, H, 2)
    mu = mu64 - centre[:, None]
    mx, my = mu[..., 0], mu[..., 1]
    px = pick(mx) + pick(l11) * z[:, None, :, 0]  # (n, H, S)
    py = pick(my) + pick(l21) * z[:, None, :, 0] + pick(l22) * z[:, None, :, 1]
    # log N(p | mu, P) + log pi = w . (x^2, xy, y^2, x, y, 1), P^-1 = [[i11, i12], [i12, i22]]
    gx, gy = i11 * mx + i12 * my, i12 * mx + i22 * my
    coef = (-0.5 * i11, -i12, -0.5 * i22, gx, gy, log_norm - 0.5 * (mx * gx + my * gy))
    w = torch.stack(coef, -1).permute(0, 2, 1, 3).reshape(n * h, m, 6).float()
    truth = target.double() - centre
    x = torch.cat([px, truth[..., 0:1]], -1).float()  # (n, H, S + 1): the draws, then the truth
    y = torch.cat([py, truth[..., 1:2]], -1).float()
    features = torch.stack([x * x, x * y, y * y, x, y, torch.ones_like(x)], 2)  # (n, H, 6, S + 1)
    exponent = torch.bmm(w, features.reshape(n * h, 6, samples + 1))  # (n H, M, S + 1)
    # densities relative to the truth's largest term: the truth's sum lies in [1, M]; a draw's may
    # overflow to inf (far denser than the truth) or underflow to 0 (far less), both compare right
    shift = exponent[..., -1:].amax(1, keepdim=True)
    density = (exponent - shift).exp_().sum(1).reshape(n, h, samples + 1)
    return (density[..., :-1] > density[..., -1:]).double().mean(-1)


class UncertaintyAccumulator:
    """Streaming sums of the uncertainty metrics of the module docstring (float64).

    Args:
        seed: seed of the Monte Carlo generator (:data:`HPD_SEED`).
        samples: Monte Carlo draws per agent (:data:`HPD_SAMPLES`).
    """

    def __init__(
        self, seed: int = HPD_SEED, samples: int = HPD_SAMPLES, coverage_fraction: float = 1.0
    ) -> None:
        if not 0.0 < coverage_fraction <= 1.0:
            raise ValueError(f"coverage_fraction must lie in (0, 1], got {coverage_fraction}")
        self.seed, self.samples, self.coverage_fraction = seed, samples, coverage_fraction
        self.generator = torch.Generator().manual_seed(seed)
        self.levels = torch.tensor(COVERAGE_LEVELS, dtype=torch.float64)
        self._hpd: Tensor | None = None  # (H, L) counts
        self._top: Tensor | None = None
        self._steps: Tensor | None = None  # (H,) agents observed per step
        self._sums = dict.fromkeys([*(f"min_ade_{k}" for k in MIN_K), *(f"min_fde_{k}" for k in MIN_K)], 0.0)
        self._sums["brier_min_fde_6"] = 0.0
        self._conf = torch.zeros(ECE_BINS, dtype=torch.float64)
        self._acc = torch.zeros(ECE_BINS, dtype=torch.float64)
        self._count = torch.zeros(ECE_BINS, dtype=torch.float64)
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
        """Add one batch (shapes as :func:`mtpgo.models.metrics.agent_metrics`; ``agent_mask`` (N,) bool)."""
        if agent_mask is not None:
            mask = mask & agent_mask[:, None]
        keep = mask.any(1)
        pi, mean, cov, target, mask = pi[keep], mean[keep], cov[keep], target[keep], mask[keep]
        n, h = mean.shape[0], mean.shape[2]
        if self._steps is None:
            self._hpd = torch.zeros(h, len(self.levels), dtype=torch.float64)
            self._top = torch.zeros_like(self._hpd)
            self._steps = torch.zeros(h, dtype=torch.float64)
        assert self._hpd is not None and self._top is not None
        if n == 0:
            return
        if self.coverage_fraction < 1.0:
            sel = torch.rand(n, generator=self.generator, dtype=torch.float64) < self.coverage_fraction
            if sel.any():
                self._coverage(pi[sel], mean[sel], cov[sel], target[sel], mask[sel])
        else:
            self._coverage(pi, mean, cov, target, mask)
        self._displacement(pi, mean, target, mask)
        self.agents += n
        self.final_agents += int(mask[:, -1].sum())

    def _coverage(self, pi: Tensor, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor) -> None:
        assert self._hpd is not None and self._top is not None and self._steps is not None
        lam = hpd_levels(pi, mean, cov, target, self.generator, self.samples).double()  # (n, H)
        top = pi.argmax(1)
        rows = torch.arange(pi.shape[0])
        lam_top = _gauss_level(mean[rows, top].double(), cov[rows, top].double(), target.double())
        w = mask.double()[..., None]
        self._hpd += ((lam[..., None] <= self.levels) * w).sum(0)
        self._top += ((lam_top[..., None] <= self.levels) * w).sum(0)
        self._steps += mask.double().sum(0)

    def _displacement(self, pi: Tensor, mean: Tensor, target: Tensor, mask: Tensor) -> None:
        n, m = pi.shape
        err = torch.linalg.vector_norm(mean - target[:, None], dim=-1).double()  # (n, M, H)
        w = mask.double()[:, None, :]
        ade = (err * w).sum(-1) / w.sum(-1).clamp_min(1.0)  # (n, M)
        fde = err[..., -1]
        final = mask[:, -1]
        order = pi.argsort(1, descending=True)
        rows = torch.arange(n)[:, None]
        for k in MIN_K:
            sel = order[:, : min(k, m)]
            f_sel, a_sel = fde[rows, sel], ade[rows, sel]
            best = f_sel.argmin(1, keepdim=True)
            min_fde = f_sel.gather(1, best)[:, 0]
            min_ade = torch.where(final, a_sel.gather(1, best)[:, 0], a_sel.min(1).values)
            self._sums[f"min_ade_{k}"] += float(min_ade.sum())
            self._sums[f"min_fde_{k}"] += float(min_fde[final].sum())
            if k == BRIER_K:
                p_sel = pi[rows, sel].double()
                p_best = (p_sel.gather(1, best)[:, 0] / p_sel.sum(1)).clamp(0, 1)
                self._sums["brier_min_fde_6"] += float((min_fde + (1 - p_best) ** 2)[final].sum())
        conf = pi.max(1).values.double()
        correct = (pi.argmax(1) == ade.argmin(1)).double()
        b = (conf * ECE_BINS).long().clamp(0, ECE_BINS - 1)
        self._conf += torch.bincount(b, conf, ECE_BINS)
        self._acc += torch.bincount(b, correct, ECE_BINS)
        self._count += torch.bincount(b, minlength=ECE_BINS).double()

    def compute(self) -> dict[str, Any]:
        """Plain-typed results (lists per step and level; NaN where nothing counted)."""
        nan = float("nan")
        out: dict[str, Any] = {
            "method": f"HPD level of the truth: exact for one component, else Monte Carlo with "
            f"{self.samples} draws per agent, seed {self.seed}",
            "levels": list(COVERAGE_LEVELS),
            "agents": self.agents,
            "final_agents": self.final_agents,
        }
        if self._steps is None or self.agents == 0:
            return out | {"hpd_coverage": [], "top_coverage": [], "steps": []}
        assert self._hpd is not None and self._top is not None
        per = self._steps.clamp_min(1.0)[:, None]
        out["steps"] = [int(v) for v in self._steps.tolist()]
        # 4 decimals: finer than the Monte Carlo's resolution, and sidecars stay small
        out["hpd_coverage"] = (self._hpd / per).round(decimals=4).tolist()
        out["top_coverage"] = (self._top / per).round(decimals=4).tolist()
        total = float(self._steps.sum())
        for name, counts in (("hpd", self._hpd), ("top", self._top)):
            for level in (0.5, 0.9, 0.95):
                out[f"{name}{round(level * 100)}"] = (
                    float(counts[:, COVERAGE_LEVELS.index(level)].sum()) / total
                )
        for name, value in self._sums.items():
            count = self.final_agents if "fde" in name else self.agents
            out[name] = value / count if count else nan
        binned = self._count.clamp_min(1.0)
        out["mode_ece"] = float((self._acc - self._conf).abs().sum()) / self.agents
        out["mode_reliability"] = {
            "bins": ECE_BINS,
            "confidence": [
                v if c else nan
                for v, c in zip((self._conf / binned).tolist(), self._count.tolist(), strict=True)
            ],
            "accuracy": [
                v if c else nan
                for v, c in zip((self._acc / binned).tolist(), self._count.tolist(), strict=True)
            ],
            "count": [int(c) for c in self._count.tolist()],
        }
        return out
