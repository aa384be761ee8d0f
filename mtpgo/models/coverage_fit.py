r"""The coverage stage of :func:`mtpgo.models.calibration.fit_calibration`.

With the weights' temperature fixed, each horizon step k gets the two parameters of
:func:`~mtpgo.models.calibration.transform_cov`, a scale :math:`s_k` and a size exponent :math:`g_k`,
chosen so that the calibrated mixture's 50 % and 95 % highest-density regions hold 50 % and 95 % of
the true positions of the fit's agents at that step. The HPD level of the truth is
:func:`mtpgo.models.uncertainty.hpd_levels` (exact for one component, else its seeded Monte Carlo,
with the same draws for every candidate, so the search is deterministic).

Steps are independent (a step's coverage depends on its own covariances only), so every step is
searched at once: for each :math:`g_k` of a grid over [-1, 0.5], then about the best at ever finer
steps, a bisection on :math:`\log s_k` holds the 95 % level (its coverage grows with :math:`s_k`), and the
:math:`g_k` whose 50 % coverage is nearest 50 % is kept. A grid, not a bisection on :math:`g_k`: the
50 % coverage is not monotone in it (any error in the sizes' spread makes the pooled errors
heavier-tailed than the mixture; a mixture heavier-tailed than the errors needs :math:`g_k < 0`
too). A step with fewer than :data:`MIN_STEP_AGENTS` observed agents keeps the ANLL stage's scale
and :math:`g_k = 0`.

Why two parameters: on unseen corpus sites the ANLL-fitted scale alone left the highD models' 50 %
regions holding 0.58-0.60 at 1 s and 0.33-0.39 at 5 s with the 95 % regions near target
(``docs/calibration.md``): the spread of the predicted sizes, not their level, was wrong.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final

import torch
from torch import Tensor

from mtpgo.models.calibration import _even_share, log_det, transform_cov
from mtpgo.models.uncertainty import HPD_SAMPLES, hpd_levels

__all__ = ["COVERAGE_FIT_AGENTS", "COVERAGE_FIT_DRAWS", "CoverageFit", "fit_coverage"]

COVERAGE_FIT_AGENTS: Final[int] = 2500  # agents the coverage stage sees at most (evenly spread)
# Monte Carlo draws per agent: those of the reported metric, whose level counts are discrete (k/256):
# fitted with fewer draws, the reported 95 % coverage came out ~0.01 high
COVERAGE_FIT_DRAWS: Final[int] = HPD_SAMPLES
COVERAGE_FIT_SEED: Final[int] = 0
MIN_STEP_AGENTS: Final[int] = 100
INNER_LEVEL, OUTER_LEVEL = 0.95, 0.5  # held by the scale, sought by the size exponent
COARSE_SIZES: Final[tuple[float, ...]] = tuple(i / 4 for i in range(-4, 3))  # g grid over [-1, 0.5], then
FINE_STEPS: Final[tuple[float, ...]] = (0.125, 0.0625, 0.03125)  # best +- each in turn
SCALE_RANGE: Final[float] = math.log(100.0)  # log s searched within the ANLL stage's +- this
SCALE_STEPS: Final[int] = 9  # bisection steps: log s to 2 ln(100) / 2^9 = 0.018


@dataclass(frozen=True)
class CoverageFit:
    """The fitted per-step parameters (H,) and plain facts about the fit."""

    log_scale: Tensor
    size_exponent: Tensor
    ref_log_det: Tensor
    facts: dict[str, Any]


def _coverage(levels: Tensor, mask: Tensor, level: float) -> Tensor:
    """Per step (H,): the share of observed agents whose truth lies in the ``level`` HPD region."""
    return ((levels <= level) & mask).double().sum(0) / mask.double().sum(0).clamp_min(1)


@torch.no_grad()
def fit_coverage(
    pi: Tensor,
    mean: Tensor,
    cov: Tensor,
    target: Tensor,
    mask: Tensor,
    log_scale: Tensor,
    agents: int = COVERAGE_FIT_AGENTS,
    draws: int = COVERAGE_FIT_DRAWS,
) -> CoverageFit:
    """Per-step ``(log s, g)`` for the 50 % and 95 % levels (module docstring).

    The search costs (7 + 6) x 10 Monte Carlo passes over ``agents`` x ``draws`` (about 5 min for a
    25-step, 8-component model on one CPU thread).

    Args:
        pi: the tempered weights (N, M).
        mean: component means (N, M, H, 2).
        cov: raw component covariances (N, M, H, 2, 2).
        target: true positions (N, H, 2).
        mask: observed steps (N, H); every agent has one.
        log_scale: the ANLL stage's log scales (H,), the centre of the search and the fallback.
        agents: at most this many agents, evenly spread.
        draws: Monte Carlo draws per agent.
    """
    pi, mean, cov, target, mask = _even_share((pi, mean, cov, target, mask), agents)
    observed = mask.sum(0)
    searched = observed >= MIN_STEP_AGENTS
    weight = mask[:, None, :].expand(-1, cov.shape[1], -1).double()
    ref = (log_det(cov) * weight).sum((0, 1)) / weight.sum((0, 1)).clamp_min(1)
    facts: dict[str, Any] = {
        "levels": [OUTER_LEVEL, INNER_LEVEL],
        "agents": int(pi.shape[0]),
        "draws": draws,
        "seed": COVERAGE_FIT_SEED,
        "steps_not_searched": int((~searched).sum()),
    }
    if not searched.any():  # too few agents at every step: nothing to search
        return CoverageFit(log_scale, torch.zeros_like(log_scale), ref, facts)
    floats = pi.float(), mean.float(), target.float()

    def levels(log_s: Tensor, size: Tensor) -> Tensor:
        calibrated = transform_cov(cov, log_s, size, ref).float()
        gen = torch.Generator().manual_seed(COVERAGE_FIT_SEED)
        return hpd_levels(floats[0], floats[1], calibrated, floats[2], gen, draws)

    def scale_for(size: Tensor) -> Tensor:  # log s per step holding the 95 % level
        lo, hi = log_scale - SCALE_RANGE, log_scale + SCALE_RANGE
        for _ in range(SCALE_STEPS):
            mid = (lo + hi) / 2
            short = _coverage(levels(mid, size), mask, INNER_LEVEL) < INNER_LEVEL
            lo, hi = torch.where(short, mid, lo), torch.where(short, hi, mid)
        return (lo + hi) / 2

    best_gap = torch.full_like(log_scale, math.inf)
    best_g, best_s = torch.zeros_like(log_scale), log_scale.clone()

    def consider(g: Tensor) -> None:
        nonlocal best_gap, best_g, best_s
        log_s = scale_for(g)
        gap = (_coverage(levels(log_s, g), mask, OUTER_LEVEL) - OUTER_LEVEL).abs()
        take = gap < best_gap
        best_gap, best_g, best_s = (
            torch.where(take, a, b) for a, b in ((gap, best_gap), (g, best_g), (log_s, best_s))
        )

    for g in COARSE_SIZES:
        consider(torch.full_like(log_scale, g))
    for dg in FINE_STEPS:
        centre = best_g.clone()
        consider(centre - dg)
        consider(centre + dg)
    size = torch.where(searched, best_g, torch.zeros_like(log_scale))
    log_s = torch.where(searched, best_s, log_scale)
    facts["gap_50"] = [round(float(v), 4) if ok else None for v, ok in zip(best_gap, searched, strict=True)]
    return CoverageFit(log_s, size, ref, facts)
