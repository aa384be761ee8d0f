r"""Post-hoc calibration of a model's mixture: a weight temperature and a per-step covariance transform.

For a prediction with weights :math:`\pi`, means :math:`\mu_{jk}` and covariances :math:`P_{jk}`
(component j, step k), the calibrated mixture is

.. math::
    \pi'_j = \operatorname{softmax}_j(\log \pi_j / T), \qquad \mu'_{jk} = \mu_{jk}, \qquad
    P'_{jk} = s_k \left(\det P_{jk} / e^{\ell_k}\right)^{g_k / 2} P_{jk},

with a temperature :math:`T > 0`, variance scales :math:`s_k > 0` and size exponents :math:`g_k`
about a reference log-determinant :math:`\ell_k` (the fit's mean, so that :math:`s_k` stays the scale
of a typical component). :math:`g_k < 0` narrows the spread of the components' sizes (small ones
grow more than large ones), :math:`g_k > 0` widens it; :math:`g_k = 0` is a plain scale. The means
are never touched and the temperature keeps the order of the weights, so the top component, and with
it ADE, FDE and MR, are the same before and after.

:func:`fit_calibration` fits in two stages on one split (the validation split after training): :math:`T`
and a first :math:`s_k` by minimising the ANLL (:mod:`mtpgo.models.metrics`'s definition) of the raw
predictions with L-BFGS over :math:`\log s_k` and :math:`\log T = \log(T_{max}) \tanh(\theta)`, then,
with that :math:`T`, :math:`(s_k, g_k)` per step so that the mixture's 50 % and 95 % highest-density
regions hold about 50 % and 95 % of the true positions, within bands, at the lowest ANLL that allows
(:func:`mtpgo.models.coverage_fit.fit_coverage`). Where steps stay outside the 50 % band at that
:math:`T`, the search is repeated at :math:`T` times (or divided by) :data:`TEMPERATURE_FACTORS` in
turn, towards a flatter mixture where the 50 % regions hold too much (its tails are heavier for the same
95 % region), and the fit with the most steps within both bands that keeps the ANLL budget below wins
(then the lower ANLL). The second stage may spend at most half of the first stage's ANLL gain over the
raw mixture: where it spends more, the result is the largest blend :math:`w` of the two, :math:`\log s_k
= (1 - w) \log s^{(1)}_k + w \log s^{(2)}_k`, :math:`g_k = w g^{(2)}_k` (and :math:`\log T` alike), that
keeps that budget (bisection on :math:`w`; :math:`w = 0` is the first stage); where the fit's agents
come from several sites, the cost is judged at its one-sided 90 % bound over them (:data:`SITE_Z`). If
the first stage does not beat the raw ANLL, the identity is the result. :math:`T` stays within
:math:`[1/T_{max}, T_{max}]` (:data:`MAX_TEMPERATURE`): an unbounded fit of a weak model drives
:math:`T` to :math:`10^7`, where float32 weights tie and the top component (so the ADE) could change.

A checkpoint stores the result (:meth:`Calibration.to_dict`, plain types, versioned; version 1, the
scale-only form of earlier checkpoints, reads with :math:`g_k = 0`); a checkpoint without it loads
with :meth:`Calibration.identity`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Final

import torch
from torch import Tensor

from mtpgo.models.losses import mixture_nll

if TYPE_CHECKING:
    from mtpgo.models.coverage_fit import CoverageFit

__all__ = [
    "ANLL_METHOD",
    "CALIBRATION_METHOD",
    "CALIBRATION_VERSION",
    "MAX_TEMPERATURE",
    "Calibration",
    "apply_calibration",
    "fit_calibration",
    "log_det",
]

CALIBRATION_VERSION: Final[int] = 2
READS_VERSIONS: Final[tuple[int, ...]] = (1, 2)  # 1: scale only (no size exponent)
CALIBRATION_METHOD: Final[str] = (
    "weight temperature by min ANLL; per-step covariance scale and size exponent at min ANLL within "
    "bands about the 50 % and 95 % HPD coverage"
)
ANLL_METHOD: Final[str] = "per-step covariance scale + mixture-weight temperature, min ANLL (L-BFGS)"
MAX_TEMPERATURE: Final[float] = 10.0
MAX_FIT_AGENTS: Final[int] = 16384  # agents the ANLL fit sees at most (evenly spread)
BLEND_BISECTIONS: Final[int] = 10  # resolution 1/1024 of the blend between the two stages
# the blend's ANLL cost is judged at its one-sided 90 % bound over the fit's sites (mean + z x the
# standard error over sites): a few large errors make a model's ANLL move between site draws
SITE_Z: Final[float] = 1.2816
_MAX_RHO2: Final[float] = 1.0 - 1e-6  # correlation² a log-determinant is computed with at most
# where the coverage stage at stage one's T leaves steps outside the 50 % band: factors on that T
# tried in turn (towards a flatter mixture where the 50 % regions hold too much, a sharper one where
# too little), each with a coverage search of its own
TEMPERATURE_FACTORS: Final[tuple[float, ...]] = (1.5, 2.25, 3.375)
_LOG_T_MAX: Final[float] = math.log(MAX_TEMPERATURE)


@dataclass(frozen=True)
class Calibration:
    """A fitted (or identity) calibration; ``method == "identity"`` means nothing was fitted.

    Attributes:
        cov_scale: variance multiplier :math:`s_k` per horizon step (H values, all > 0).
        temperature: :math:`T` of the mixture weights (> 0).
        size_exponent: :math:`g_k` per horizon step (H values; both this and ``ref_log_det`` left
            empty: all 0, a plain scale).
        ref_log_det: ℓ_k per horizon step, log m⁴ (H values).
        method: how it was fitted (:data:`CALIBRATION_METHOD`) or ``"identity"``.
        fitted_on: plain facts about the fit (split, scenes, agents, ANLL before/after, ...).
        coverage: plain coverage before/after on ``fitted_on``'s split (filled by the fitting code).
    """

    cov_scale: tuple[float, ...]
    temperature: float = 1.0
    method: str = "identity"
    fitted_on: dict[str, Any] = field(default_factory=dict)
    coverage: dict[str, Any] = field(default_factory=dict)
    size_exponent: tuple[float, ...] = ()
    ref_log_det: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not self.cov_scale:
            raise ValueError("calibration: cov_scale needs one value per horizon step, got none")
        bad = [s for s in self.cov_scale if not (math.isfinite(s) and s > 0)]
        if bad:
            raise ValueError(f"calibration: cov_scale values must be finite and > 0, got {bad[:3]}")
        if not (math.isfinite(self.temperature) and self.temperature > 0):
            raise ValueError(f"calibration: temperature must be finite and > 0, got {self.temperature!r}")
        if not self.size_exponent and not self.ref_log_det:  # a plain scale: g = 0 about 0
            zeros = (0.0,) * len(self.cov_scale)
            object.__setattr__(self, "size_exponent", zeros)
            object.__setattr__(self, "ref_log_det", zeros)
        for name in ("size_exponent", "ref_log_det"):
            values = getattr(self, name)
            if len(values) != len(self.cov_scale):
                raise ValueError(
                    f"calibration: {name} has {len(values)} values, cov_scale {len(self.cov_scale)}"
                )
            if not all(math.isfinite(v) for v in values):
                raise ValueError(f"calibration: {name} values must be finite")

    @classmethod
    def identity(cls, horizon: int) -> Calibration:
        """The calibration that changes nothing (what checkpoints without one load with)."""
        return cls(cov_scale=(1.0,) * horizon)

    @property
    def fitted(self) -> bool:
        """Whether this is a fitted calibration (not the identity placeholder)."""
        return self.method != "identity"

    @property
    def sized(self) -> bool:
        """Whether any size exponent is non-zero (else the covariance transform is a plain scale)."""
        return any(g != 0.0 for g in self.size_exponent)

    def to_dict(self) -> dict[str, Any]:
        """Plain-typed form stored in checkpoints and sidecars."""
        return {
            "version": CALIBRATION_VERSION,
            "method": self.method,
            "temperature": float(self.temperature),
            "cov_scale": [float(s) for s in self.cov_scale],
            "size_exponent": [float(g) for g in self.size_exponent],
            "ref_log_det": [float(v) for v in self.ref_log_det],
            "fitted_on": dict(self.fitted_on),
            "coverage": dict(self.coverage),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], horizon: int) -> Calibration:
        """Read :meth:`to_dict`'s form back (version 1, without size exponents, reads as all 0).

        Raises:
            ValueError: another version, or per-step values that do not have ``horizon`` entries.
        """
        version = data.get("version")
        if version not in READS_VERSIONS:
            raise ValueError(f"calibration version {version!r}, this mtpgo reads {list(READS_VERSIONS)}")
        scale = tuple(float(s) for s in data.get("cov_scale", ()))
        if len(scale) != horizon:
            raise ValueError(f"calibration has {len(scale)} cov_scale values, the model {horizon} steps")
        size = tuple(float(g) for g in data.get("size_exponent") or ())
        ref = tuple(float(v) for v in data.get("ref_log_det") or ())
        return cls(
            cov_scale=scale,
            temperature=float(data.get("temperature", 1.0)),
            method=str(data.get("method", "identity")),
            fitted_on=dict(data.get("fitted_on") or {}),
            coverage=dict(data.get("coverage") or {}),
            size_exponent=size,
            ref_log_det=ref,
        )


def log_det(cov: Tensor) -> Tensor:
    """log|P| of 2 x 2 covariances (..., 2, 2), robust to float rounding of nearly singular ones."""
    a, b, c = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    rho2 = (b * b / (a * c)).clamp(max=_MAX_RHO2)
    return torch.log(a) + torch.log(c) + torch.log1p(-rho2)


def temper(pi: Tensor, log_t: Tensor) -> Tensor:
    """The weights at temperature exp(log_t) (their order kept)."""
    return torch.softmax(torch.log(pi.clamp_min(1e-30)) / log_t.exp(), dim=-1)


def transform_cov(
    cov: Tensor, log_s: Tensor, size: Tensor | None = None, ref: Tensor | None = None
) -> Tensor:
    """:math:`P'` of the module docstring for cov (N, M, H, 2, 2); ``size``/``ref`` None: a plain scale."""
    if size is None or ref is None:
        return cov * log_s.exp()[:, None, None]
    factor = torch.exp(log_s + 0.5 * size * (log_det(cov) - ref))  # (N, M, H)
    return cov * factor[..., None, None]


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
    size = ref = None
    if calibration.sized:
        size = torch.tensor(calibration.size_exponent, dtype=cov.dtype)
        ref = torch.tensor(calibration.ref_log_det, dtype=cov.dtype)
    return temper(pi, log_t), transform_cov(cov, log_s, size, ref)


def _nll_shares(pi: Tensor, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """(N, H): each observed step's NLL over its agent's observed steps (0 where unobserved)."""
    nll = torch.where(mask, mixture_nll(pi, mean, cov, target), torch.zeros((), dtype=cov.dtype))
    return nll / mask.sum(1, keepdim=True).clamp_min(1)


def step_nll(pi: Tensor, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Each step's share of the ANLL (H,): the ANLL is their sum (float64 inputs)."""
    return _nll_shares(pi, mean, cov, target, mask).mean(0)


def agent_nll(pi: Tensor, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Each agent's mean NLL over its observed steps (N,): the ANLL is their mean (float64 inputs)."""
    return _nll_shares(pi, mean, cov, target, mask).sum(1)


def site_error(values: Tensor, site: Tensor | None) -> float:
    """The standard error of ``values.mean()`` with the agents clustered by ``site`` (0: one site or none)."""
    if site is None:
        return 0.0
    ids, inverse = torch.unique(site, return_inverse=True)
    if ids.numel() < 2:
        return 0.0
    totals = torch.zeros(ids.numel(), dtype=values.dtype).index_add_(0, inverse, values - values.mean())
    g = ids.numel()
    return math.sqrt(float((totals * totals).sum()) * g / (g - 1)) / values.numel()


def _anll(pi: Tensor, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """ANLL: mean NLL over each agent's observed steps, then over agents (float64 inputs)."""
    return step_nll(pi, mean, cov, target, mask).sum()


def _gather(
    predictions: Iterable[tuple[Tensor, Tensor, Tensor, Tensor, Tensor]],
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    parts = [tuple(t.detach().double() if t.is_floating_point() else t for t in p) for p in predictions]
    keep = [p[4].any(1) for p in parts]
    pi, mean, cov, target, mask = (
        torch.cat([p[i][k] for p, k in zip(parts, keep, strict=True)]) for i in range(5)
    )
    if pi.shape[0] == 0:
        raise ValueError("fit_calibration: no agent with an observed future step")
    return pi, mean, cov, target, mask


def _even_share(tensors: tuple[Tensor, ...], most: int | None) -> tuple[Tensor, ...]:
    total = tensors[0].shape[0]
    if most is None or total <= most:
        return tensors
    pick = torch.linspace(0, total - 1, most, dtype=torch.float64).round().long()
    return tuple(t[pick] for t in tensors)


def _fit_anll(
    pi: Tensor, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor, iterations: int
) -> tuple[Tensor, Tensor]:
    """Stage one: ``(log T, log s)`` minimising the ANLL (L-BFGS from the identity)."""
    theta = torch.zeros((), dtype=torch.float64, requires_grad=True)
    t_max = math.log(MAX_TEMPERATURE)
    log_s = torch.zeros(cov.shape[2], dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([theta, log_s], lr=0.5, max_iter=iterations, line_search_fn="strong_wolfe")

    def closure() -> Tensor:
        opt.zero_grad()
        log_t = t_max * torch.tanh(theta)
        loss = _anll(temper(pi, log_t), mean, transform_cov(cov, log_s), target, mask)
        loss.backward()
        return loss

    with torch.enable_grad():
        opt.step(closure)
    return (t_max * torch.tanh(theta)).detach(), log_s.detach()


class _StageTwo:
    """A coverage-stage fit at the temperature ``exp(log_t)``, blended towards stage one (weight w)."""

    def __init__(
        self,
        log_t: Tensor,
        fit: CoverageFit,
        every: tuple[Tensor, Tensor, Tensor, Tensor, Tensor],
        stage_one: tuple[Tensor, Tensor, Tensor],
        site: Tensor | None,
        allowed: float,
    ) -> None:
        self.log_t, self.fit, self.every, self.site, self.allowed = log_t, fit, every, site, allowed
        self.one_log_t, self.one_log_s, self.one = stage_one  # the last: each agent's ANLL at stage one

    def blend(self, weight: float) -> tuple[Tensor, Tensor, Tensor]:
        """(log scale, size exponent, log T) at ``weight``: 0 is stage one, 1 this fit."""
        scale = self.one_log_s + weight * (self.fit.log_scale - self.one_log_s)
        return scale, weight * self.fit.size_exponent, self.one_log_t + weight * (self.log_t - self.one_log_t)

    def agents(self, weight: float) -> Tensor:
        """Each agent's ANLL at blend ``weight``."""
        pi, mean, cov, target, mask = self.every
        scale, size, log_t = self.blend(weight)
        with torch.no_grad():
            new = transform_cov(cov, scale, size, self.fit.ref_log_det)
            return agent_nll(temper(pi, log_t), mean, new, target, mask)

    def within(self, weight: float, agents: Tensor | None = None) -> bool:
        """Whether the cost over stage one at ``weight`` keeps the budget (at its bound over sites).

        ``agents``: each agent's ANLL at ``weight`` where the caller has it already.
        """
        cost = (self.agents(weight) if agents is None else agents) - self.one
        if not bool(torch.isfinite(cost).all()):
            return False
        return float(cost.mean()) + SITE_Z * site_error(cost, self.site) <= self.allowed

    @functools.cached_property
    def whole(self) -> tuple[bool, int, int, float]:
        """(within the budget, steps within both bands, bands met in all, -ANLL) of the whole fit."""
        met = [m for m in self.fit.facts.get("bands_met", ()) if m is not None]
        agents = self.agents(1.0)
        return self.within(1.0, agents), sum(m == 2 for m in met), sum(met), -float(agents.mean())

    def direction(self) -> int:
        """Which way to move T: +1 (flatter) where the 50 % region holds too much, -1 too little.

        Counted over the steps within the 95 % band alone; 0 where none misses (or the fit does not say).
        """
        facts = self.fit.facts
        pairs = zip(facts.get("bands_met", ()), facts.get("held_50", ()), strict=False)
        signs = [1 if held > 0.5 else -1 for met, held in pairs if met == 1 and held is not None]
        return (sum(signs) > 0) - (sum(signs) < 0)

    def summary(self) -> dict[str, Any]:
        within, both, _, anll = self.whole
        temperature = float(self.log_t.exp())
        return {"temperature": temperature, "both_bands": both, "within_budget": within, "anll": -anll}


def fit_calibration(
    predictions: Iterable[tuple[Tensor, Tensor, Tensor, Tensor, Tensor]],
    facts: Mapping[str, Any] | None = None,
    iterations: int = 100,
    max_agents: int | None = MAX_FIT_AGENTS,
    coverage: bool = True,
    sites: Sequence[Tensor] | None = None,
) -> Calibration:
    """Fit :math:`T`, :math:`s_k` and :math:`g_k` (see the module docstring).

    Args:
        predictions: batches ``(pi, mean, cov, target, mask)`` shaped as
            :func:`mtpgo.models.metrics.agent_metrics`'s arguments (agents with no observed step are
            dropped).
        facts: plain data recorded in ``fitted_on`` (e.g. the split and its size).
        iterations: L-BFGS iterations at most.
        max_agents: the ANLL stage fits on at most this many agents, evenly spread over the given
            order (``None``: all); 26 parameters need far fewer agents than a corpus's validation
            split holds. The coverage stage takes its own even share
            (:data:`mtpgo.models.coverage_fit.COVERAGE_FIT_AGENTS`).
        coverage: run the coverage stage (``False``: stage one only, the version-1 method).
        sites: per batch of ``predictions``, each agent's site (e.g. its recording): the blend's
            ANLL cost is then judged at its one-sided bound over sites (:data:`SITE_Z`); ``None`` or
            a single site: at its mean.

    Raises:
        ValueError: no agent has an observed future step.
    """
    from mtpgo.models.coverage_fit import fit_coverage

    batches = list(predictions)
    every = _gather(batches)
    site = None
    if sites is not None:
        site = torch.cat([s[b[4].any(1)] for s, b in zip(sites, batches, strict=True)])
    total = every[0].shape[0]
    pi, mean, cov, target, mask = _even_share(every, max_agents)
    horizon = cov.shape[2]
    with torch.no_grad():
        before = float(step_nll(*every).sum())
    log_t, log_s = _fit_anll(pi, mean, cov, target, mask, iterations)
    tempered = temper(every[0], log_t)
    with torch.no_grad():
        anll_fit = float(_anll(tempered, every[1], transform_cov(every[2], log_s), every[3], every[4]))
    record = {**dict(facts or {}), "agents": int(total), "agents_fitted": int(pi.shape[0])}
    record["anll_before"] = before
    if not (math.isfinite(anll_fit) and anll_fit < before):
        return Calibration(
            cov_scale=(1.0,) * horizon, method="identity", fitted_on=record | {"anll_after": before}
        )
    temperature = float(log_t.exp())
    stage_one = Calibration(
        cov_scale=tuple(float(v) for v in log_s.exp()),
        temperature=temperature,
        method=ANLL_METHOD,
        fitted_on=record | {"anll_after": anll_fit},
    )
    if not coverage:
        return stage_one
    _, mean, cov, target, mask = every
    # the coverage stage may spend at most half of stage one's ANLL gain over raw: at the edge of the
    # raw ANLL on the fit's sites it can end up worse than raw on others
    allowed = 0.5 * (before - anll_fit)
    one = agent_nll(tempered, mean, transform_cov(cov, log_s), target, mask)  # stage one, per agent

    def stage_two(log_tc: Tensor) -> _StageTwo:
        fit = fit_coverage(temper(every[0], log_tc), *every[1:], log_s)
        return _StageTwo(log_tc, fit, every, (log_t, log_s, one), site, allowed)

    # stage one's T first; where steps miss the 50 % band at T, a T further in the direction that
    # moves their 50 % region (a flatter mixture has heavier tails: its 50 % region holds less at the
    # same 95 % region)
    tried = [stage_two(log_t)]
    direction = tried[0].direction()
    for factor in TEMPERATURE_FACTORS if direction else ():
        log_tc = (log_t + direction * math.log(factor)).clamp(-_LOG_T_MAX, _LOG_T_MAX)
        if bool(log_tc == tried[-1].log_t):  # at the bound already
            break
        tried.append(stage_two(log_tc))
        if tried[-1].direction() != direction:  # none misses any more, or past the best
            break
    chosen = max(tried, key=lambda t: t.whole)
    fit, within, agents = chosen.fit, chosen.within, chosen.agents
    facts = dict(fit.facts)
    if len(tried) > 1:
        facts["temperatures"] = [t.summary() for t in tried]

    weight = 1.0
    if not within(weight):
        low, high = 0.0, 1.0  # blend(low) keeps the budget (stage one does), blend(high) does not
        for _ in range(BLEND_BISECTIONS):
            mid = 0.5 * (low + high)
            low, high = (mid, high) if within(mid) else (low, mid)
        weight = low
    facts["blend"] = weight
    if site is not None:
        facts["sites"] = int(torch.unique(site).numel())
    scale, size, log_tw = chosen.blend(weight)
    anll_cov = float(agents(weight).mean())
    if weight > 0.0:
        return Calibration(
            tuple(float(v) for v in scale.exp()), float(log_tw.exp()), CALIBRATION_METHOD,
            record | {"anll_after": anll_cov, "anll_after_stage_one": anll_fit, "coverage_fit": facts},
            size_exponent=tuple(float(g) for g in size),
            ref_log_det=tuple(float(v) for v in fit.ref_log_det),
        )  # fmt: skip
    return Calibration(
        stage_one.cov_scale, temperature, ANLL_METHOD,
        stage_one.fitted_on | {"coverage_fit": facts | {"kept": False, "anll_after": anll_cov}},
    )  # fmt: skip
