r"""The coverage stage of :func:`mtpgo.models.calibration.fit_calibration`.

With the weights' temperature fixed, each horizon step k gets the two parameters of
:func:`~mtpgo.models.calibration.transform_cov`, a scale :math:`s_k` and a size exponent :math:`g_k`,
chosen so that the calibrated mixture's 50 % and 95 % highest-density regions hold between
:data:`OUTER_BAND` and :data:`INNER_BAND` of the true positions of the fit's agents at that step, at
the lowest ANLL that allows. The HPD level of the truth is :func:`mtpgo.models.uncertainty.hpd_levels`
(exact for one component, else its seeded Monte Carlo, with the same draws for every candidate, so the
search is deterministic).

The weights' temperature is the caller's (:func:`~mtpgo.models.calibration.fit_calibration` tries
several where a step's 50 % region stays outside its band). Steps are independent (a step's coverage and
its share of the ANLL depend on its own covariances only), so every step is searched at once. For each
:math:`g_k` of a grid over [-1, 0.5], then about the best at ever finer steps: the ANLL-optimal
:math:`\log s_k` (golden section); if a coverage lies outside its band there, a bisection moves
:math:`\log s_k` towards the band (both coverages grow with :math:`s_k`) to the nearest point where the
coverages that were too high (or too low) are back within it. Both points are candidates: one within
both bands beats one within the 95 % band alone, and the lower ANLL share decides between two of a kind;
a step that no candidate brings within the 95 % band keeps the ANLL stage's scale and :math:`g_k = 0`
(the candidate nearest the bands can cost much: round/2xi-rk4's 50 % region at 0.2 s came no nearer than
0.10 to its band, at 0.25 of ANLL). A grid, not a bisection on :math:`g_k`: the 50 % coverage is not
monotone in it (any error in the sizes' spread makes the pooled errors heavier-tailed than the mixture;
a mixture heavier-tailed than the errors needs :math:`g_k < 0` too). A step with fewer than
:data:`MIN_STEP_AGENTS` observed agents keeps the ANLL stage's scale and :math:`g_k = 0` as well.

Why bands and not the levels themselves: the ANLL share of a step is about quadratic in
:math:`\log s_k` near its optimum, so holding a level exactly where the optimum lies just outside its
band costs far more than reaching the band; round/3xi-rk4's 95 % region held 0.98 at 4-5 s at the
ANLL optimum, and holding 0.95 there cost 0.08 of ANLL on the fit's sites, more than the whole gain of
the ANLL stage. Why two parameters: on unseen corpus sites the ANLL-fitted scale alone left the highD
models' 50 % regions holding 0.58-0.60 at 1 s and 0.33-0.39 at 5 s with the 95 % regions near target
(``docs/calibration.md``): the spread of the predicted sizes, not their level, was wrong.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

import torch
from torch import Tensor

from mtpgo.models.calibration import _even_share, log_det, transform_cov
from mtpgo.models.losses import mahalanobis_2d
from mtpgo.models.uncertainty import HPD_SAMPLES, hpd_levels

__all__ = ["COVERAGE_FIT_AGENTS", "COVERAGE_FIT_DRAWS", "CoverageFit", "fit_coverage"]

COVERAGE_FIT_AGENTS: Final[int] = 2500  # agents the coverage stage sees at most (evenly spread)
# Monte Carlo draws per agent: those of the reported metric, whose level counts are discrete (k/256):
# fitted with fewer draws, the reported 95 % coverage came out ~0.01 high
COVERAGE_FIT_DRAWS: Final[int] = HPD_SAMPLES
COVERAGE_FIT_SEED: Final[int] = 0
MIN_STEP_AGENTS: Final[int] = 100
INNER_LEVEL, OUTER_LEVEL = 0.95, 0.5
# the coverages the fit brings each step within: the targets (92-98 %, 45-55 %) less a margin
# for the shift between site draws (docs/calibration.md): the 50 % region's coverage has a standard
# deviation of 0.06-0.08 over sites, so 40 fit sites against 20 others differ by about 0.02 (one
# standard error); at 47-53 % the ANLL put round/uc-rk4 at 0.53 and its unseen sites held 0.55-0.58
INNER_BAND: Final[tuple[float, float]] = (0.94, 0.96)
OUTER_BAND: Final[tuple[float, float]] = (0.48, 0.52)
COARSE_SIZES: Final[tuple[float, ...]] = tuple(i / 4 for i in range(-4, 3))  # g grid over [-1, 0.5], then
FINE_STEPS: Final[tuple[float, ...]] = (0.125, 0.0625, 0.03125)  # best +- each in turn
SCALE_RANGE: Final[float] = math.log(100.0)  # log s searched within the ANLL stage's +- this
SCALE_STEPS: Final[int] = 9  # bisection steps: log s to ln(100) / 2^9 = 0.009
GOLDEN_STEPS: Final[int] = 40  # golden-section steps for the ANLL-optimal log s: to 2 ln(100) x 0.618^40
_GOLDEN: Final[float] = (math.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class CoverageFit:
    """The fitted per-step parameters (H,) and plain facts about the fit."""

    log_scale: Tensor
    size_exponent: Tensor
    ref_log_det: Tensor
    facts: dict[str, Any]


def _step_nll(
    pi: Tensor, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor, ref: Tensor
) -> Callable[[Tensor, Tensor], Tensor]:
    """``(log s, g) -> step_nll(pi, mean, transform_cov(cov, log s, g, ref), target, mask)`` (H,).

    :math:`P' = fP` has :math:`|P'| = f^2|P|` and Mahalanobis distance :math:`d^2 / f`, so both are
    computed once for the raw covariances and a candidate costs one exp and one logsumexp (the golden
    sections evaluate about a thousand; float64, as :func:`~mtpgo.models.calibration.step_nll`).
    """
    maha, det = mahalanobis_2d(target[:, None] - mean, cov)  # (N, M, H)
    base = torch.log(pi.clamp_min(1e-30))[..., None] - math.log(2.0 * math.pi) - 0.5 * torch.log(det)
    centred = log_det(cov) - ref  # what the size exponent multiplies (transform_cov)
    share = mask.to(cov.dtype) / mask.sum(1, keepdim=True).clamp_min(1)  # a step's share of its agent

    def nll(log_s: Tensor, size: Tensor) -> Tensor:
        log_f = log_s + 0.5 * size * centred  # (N, M, H)
        step = -torch.logsumexp(base - log_f - 0.5 * maha * torch.exp(-log_f), dim=1)  # (N, H)
        return torch.where(mask, step * share, torch.zeros((), dtype=step.dtype)).mean(0)

    return nll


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
    """Per-step ``(log s, g)`` within the 50 % and 95 % bands at the lowest ANLL (module docstring).

    The search costs (7 + 6) x 11 Monte Carlo passes at most over ``agents`` x ``draws`` (10 where the
    bisection brings every moved step back; about 2.5 min for a 25-step, 8-component model on one CPU
    thread beside another job: ``docs/calibration.md``, "What a fit costs").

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
        "bands": [list(OUTER_BAND), list(INNER_BAND)],
        "agents": int(pi.shape[0]),
        "draws": draws,
        "seed": COVERAGE_FIT_SEED,
        "steps_not_searched": int((~searched).sum()),
    }
    if not searched.any():  # too few agents at every step: nothing to search
        return CoverageFit(log_scale, torch.zeros_like(log_scale), ref, facts)
    floats = pi.float(), mean.float(), target.float()

    def coverages(log_s: Tensor, size: Tensor) -> tuple[Tensor, Tensor]:  # 50 %, 95 % per step
        calibrated = transform_cov(cov, log_s, size, ref).float()
        gen = torch.Generator().manual_seed(COVERAGE_FIT_SEED)
        lam = hpd_levels(floats[0], floats[1], calibrated, floats[2], gen, draws)
        return _coverage(lam, mask, OUTER_LEVEL), _coverage(lam, mask, INNER_LEVEL)

    nll = _step_nll(pi, mean, cov, target, mask, ref)  # each step's ANLL share (H,)

    def optimum(size: Tensor) -> Tensor:  # the ANLL-optimal log s per step (golden section)
        lo, hi = log_scale - SCALE_RANGE, log_scale + SCALE_RANGE
        for _ in range(GOLDEN_STEPS):
            a, b = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
            left = ~(nll(a, size) > nll(b, size))  # an inf share on the right keeps the left
            lo, hi = torch.where(left, lo, a), torch.where(left, b, hi)
        return (lo + hi) / 2

    def met(c50: Tensor, c95: Tensor) -> Tensor:  # per step: 2 both bands, 1 the 95 % band only, 0 neither
        in95 = (c95 >= INNER_BAND[0]) & (c95 <= INNER_BAND[1])
        in50 = (c50 >= OUTER_BAND[0]) & (c50 <= OUTER_BAND[1])
        return in95.long() * (1 + in50.long())

    def candidates(size: Tensor) -> list[tuple[Tensor, Tensor]]:  # (log s, bands met): optimum, moved
        start = optimum(size)
        c50, c95 = coverages(start, size)
        found = [(start, met(c50, c95))]
        wide = (c50 > OUTER_BAND[1]) | (c95 > INNER_BAND[1])
        narrow = (c50 < OUTER_BAND[0]) | (c95 < INNER_BAND[0])
        move = (wide ^ narrow) & searched  # one is too high and the other too low: s cannot fix it
        if move.any():
            near, far = start, start + torch.where(wide, -SCALE_RANGE, SCALE_RANGE)
            at_far = torch.full_like(c50, math.nan), torch.full_like(c95, math.nan)  # coverages at far
            for _ in range(SCALE_STEPS):
                mid = (near + far) / 2
                m50, m95 = coverages(mid, size)
                back = torch.where(
                    wide, (m50 <= OUTER_BAND[1]) & (m95 <= INNER_BAND[1]),
                    (m50 >= OUTER_BAND[0]) & (m95 >= INNER_BAND[0]),
                )  # fmt: skip
                near, far = torch.where(back, near, mid), torch.where(back, mid, far)
                at_far = torch.where(back, m50, at_far[0]), torch.where(back, m95, at_far[1])
            moved = torch.where(move, far, start)
            if bool((move & at_far[0].isnan()).any()):  # never back: far is still the range's end
                end50, end95 = coverages(moved, size)
                at_far = (
                    torch.where(at_far[0].isnan(), end50, at_far[0]),
                    torch.where(at_far[1].isnan(), end95, at_far[1]),
                )
            found.append((moved, torch.where(move, met(*at_far), 0)))
        return found

    # the ANLL stage's scale (g = 0) unless a candidate meets the 95 % band, or both
    best_met = torch.zeros_like(log_scale, dtype=torch.long)
    best_nll = torch.full_like(log_scale, math.inf)
    best_g, best_s = torch.zeros_like(log_scale), log_scale.clone()

    def consider(g: Tensor) -> None:
        nonlocal best_met, best_nll, best_g, best_s
        for log_s, bands in candidates(g):
            share = nll(log_s, g)
            take = (bands > best_met) | ((bands == best_met) & (bands > 0) & (share < best_nll))
            take &= torch.isfinite(share)
            best_met, best_nll, best_g, best_s = (
                torch.where(take, a, b)
                for a, b in ((bands, best_met), (share, best_nll), (g, best_g), (log_s, best_s))
            )

    for g in COARSE_SIZES:
        consider(torch.full_like(log_scale, g))
    for dg in FINE_STEPS:
        centre = best_g.clone()
        consider(centre - dg)
        consider(centre + dg)
    size = torch.where(searched, best_g, torch.zeros_like(log_scale))
    log_s = torch.where(searched, best_s, log_scale)
    facts["bands_met"] = [int(v) if ok else None for v, ok in zip(best_met, searched, strict=True)]
    held = coverages(log_s, size)
    for name, values in zip(("held_50", "held_95"), held, strict=True):
        facts[name] = [round(float(v), 4) if ok else None for v, ok in zip(values, searched, strict=True)]
    return CoverageFit(log_s, size, ref, facts)
