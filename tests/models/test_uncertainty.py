"""Uncertainty metrics: HPD and top-component coverage, minADE/minFDE_k, Brier-minFDE, mode ECE."""

from __future__ import annotations

import math

import pytest
import torch

from mtpgo.models.uncertainty import COVERAGE_LEVELS, UncertaintyAccumulator, hpd_levels


def _random_mixture(n: int, m: int, h: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    gen = torch.Generator().manual_seed(seed)
    pi = torch.softmax(torch.randn(n, m, generator=gen), 1)
    mean = 3.0 * torch.randn(n, m, h, 2, generator=gen)
    a = 0.5 * torch.randn(n, m, h, 2, 2, generator=gen)
    cov = a @ a.transpose(-1, -2) + 0.1 * torch.eye(2)
    return pi, mean, cov, gen


def _draw(pi: torch.Tensor, mean: torch.Tensor, cov: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """One truth per agent and step drawn from the mixture itself (a calibrated model)."""
    n, _, h, _ = mean.shape
    comp = torch.multinomial(pi, 1, generator=gen)[:, 0]
    rows = torch.arange(n)
    chol = torch.linalg.cholesky(cov[rows, comp])
    z = torch.randn(n, h, 2, 1, generator=gen)
    return mean[rows, comp] + (chol @ z).squeeze(-1)


def test_truth_from_the_mixture_is_covered_at_the_nominal_level() -> None:
    pi, mean, cov, gen = _random_mixture(1500, 3, 4)
    acc = UncertaintyAccumulator()
    acc.update(pi, mean, cov, _draw(pi, mean, cov, gen), torch.ones(1500, 4, dtype=torch.bool))
    out = acc.compute()
    for level, key in ((0.5, "hpd50"), (0.9, "hpd90"), (0.95, "hpd95")):
        assert out[key] == pytest.approx(level, abs=0.03)
    per_step = torch.tensor(out["hpd_coverage"], dtype=torch.float64)  # (H, L)
    assert per_step.shape == (4, len(COVERAGE_LEVELS))
    assert torch.allclose(per_step, torch.tensor(COVERAGE_LEVELS, dtype=torch.float64), atol=0.06)
    assert out["top95"] < out["hpd95"] - 0.1  # the top component alone misses the other modes


def test_overconfident_mixture_undercovers() -> None:
    pi, mean, cov, gen = _random_mixture(800, 2, 3, seed=1)
    truth = _draw(pi, mean, cov, gen)
    acc = UncertaintyAccumulator()
    acc.update(pi, mean, cov / 9.0, truth, torch.ones(800, 3, dtype=torch.bool))
    assert acc.compute()["hpd95"] < 0.8


def test_one_component_level_is_exact() -> None:
    mean = torch.zeros(1, 1, 1, 2)
    cov = torch.eye(2).expand(1, 1, 1, 2, 2)
    target = torch.tensor([[[2.0, 0.0]]])  # Mahalanobis distance 2
    level = hpd_levels(torch.ones(1, 1), mean, cov, target, torch.Generator())
    assert float(level) == pytest.approx(1 - math.exp(-2.0))


def test_monte_carlo_level_matches_the_exact_one_far_from_the_origin() -> None:
    # four equal components are one Gaussian, whose level is exact; 5 km from the origin with 5 cm of
    # spread, where float32 coordinates would lose the draws' offsets
    n, h = 400, 3
    gen = torch.Generator().manual_seed(3)
    cov = torch.tensor([[0.0025, 0.001], [0.001, 0.004]]).expand(n, 4, h, 2, 2)
    centre = torch.tensor([5000.0, -3000.0])
    mean = centre.expand(n, 4, h, 2)
    target = centre + 0.15 * torch.randn(n, h, 2, generator=gen)
    pi = torch.softmax(torch.randn(n, 4, generator=gen), -1)
    mc = hpd_levels(pi, mean, cov, target, torch.Generator().manual_seed(0))
    exact = hpd_levels(torch.ones(n, 1), mean[:, :1], cov[:, :1], target, torch.Generator())
    assert float((mc - exact).abs().mean()) < 0.03  # 256 draws: a standard error of at most 0.031
    assert float((mc - exact).abs().max()) < 0.15


def test_monte_carlo_is_seeded() -> None:
    pi, mean, cov, gen = _random_mixture(100, 3, 2, seed=2)
    truth = _draw(pi, mean, cov, gen)
    mask = torch.ones(100, 2, dtype=torch.bool)
    runs = []
    for _ in range(2):
        acc = UncertaintyAccumulator(seed=5)
        acc.update(pi, mean, cov, truth, mask)
        runs.append(acc.compute()["hpd_coverage"])
    assert runs[0] == runs[1]


def test_min_k_errors_brier_and_mode_calibration() -> None:
    # component 0 (weight 0.75) is 3 m off at every step, component 1 (weight 0.25) sits on the truth
    target = torch.zeros(2, 2, 2)
    mean = torch.zeros(2, 2, 2, 2)
    mean[:, 0, :, 0] = 3.0
    pi = torch.tensor([[0.75, 0.25], [0.75, 0.25]])
    cov = torch.eye(2).expand(2, 2, 2, 2, 2)
    acc = UncertaintyAccumulator()
    acc.update(pi, mean, cov, target, torch.ones(2, 2, dtype=torch.bool))
    out = acc.compute()
    assert out["min_fde_1"] == pytest.approx(3.0) and out["min_ade_1"] == pytest.approx(3.0)
    assert out["min_fde_6"] == pytest.approx(0.0) and out["min_ade_8"] == pytest.approx(0.0)
    assert out["brier_min_fde_6"] == pytest.approx((1 - 0.25) ** 2)
    # top weight 0.75, never the closest: ECE 0.75, in the [0.7, 0.8) bin
    assert out["mode_ece"] == pytest.approx(0.75)
    assert out["mode_reliability"]["count"][7] == 2 and out["mode_reliability"]["accuracy"][7] == 0.0


def test_masks_select_agents_and_steps() -> None:
    pi, mean, cov, gen = _random_mixture(6, 2, 3, seed=3)
    truth = _draw(pi, mean, cov, gen)
    mask = torch.ones(6, 3, dtype=torch.bool)
    mask[0] = False  # never observed: not counted
    mask[1, -1] = False  # not observed at the end: no final metrics
    acc = UncertaintyAccumulator()
    acc.update(pi, mean, cov, truth, mask, agent_mask=torch.tensor([True] * 5 + [False]))
    out = acc.compute()
    assert (out["agents"], out["final_agents"]) == (4, 3)
    assert out["steps"] == [4, 4, 3]
    assert UncertaintyAccumulator().compute()["hpd_coverage"] == []


def test_coverage_on_a_share_of_the_agents_keeps_the_other_metrics() -> None:
    from mtpgo.models.uncertainty import COVERAGE_SCENES, UncertaintyAccumulator, coverage_fraction

    gen = torch.Generator().manual_seed(3)
    n, m, h = 400, 2, 5
    pi = torch.softmax(torch.randn(n, m, generator=gen), 1)
    mean = torch.randn(n, m, h, 2, generator=gen)
    cov = torch.eye(2).expand(n, m, h, 2, 2).clone()
    target = mean[:, 0] + torch.randn(n, h, 2, generator=gen)
    mask = torch.ones(n, h, dtype=torch.bool)
    full, half = UncertaintyAccumulator(), UncertaintyAccumulator(coverage_fraction=0.5)
    for acc in (full, half):
        acc.update(pi, mean, cov, target, mask)
    a, b = full.compute(), half.compute()
    assert 150 < b["steps"][0] < 250 and a["steps"][0] == n  # coverage on about half the agents
    assert b["min_ade_1"] == a["min_ade_1"] and b["brier_min_fde_6"] == a["brier_min_fde_6"]
    assert abs(b["hpd95"] - a["hpd95"]) < 0.06
    assert coverage_fraction(COVERAGE_SCENES) == 1.0 and coverage_fraction(4 * COVERAGE_SCENES) == 0.25
    with pytest.raises(ValueError, match="coverage_fraction"):
        UncertaintyAccumulator(coverage_fraction=0.0)
