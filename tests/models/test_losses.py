"""Losses: NLL against scipy, EWTA winner selection, speed/yaw supervision, the epoch schedule."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from mtpgo.models.losses import (
    LossSchedule,
    LossWeights,
    component_errors,
    ewta_loss,
    kinematics_loss,
    masked_step_sum,
    mixture_nll,
    mode_loss,
    nll_loss,
    training_loss,
    wrap_angle,
)

torch.set_num_threads(1)


def _random_mixture(
    gen: torch.Generator, n: int = 5, m: int = 3, h: int = 4
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    pi = torch.softmax(torch.randn(n, m, generator=gen, dtype=torch.float64), dim=1)
    mean = torch.randn(n, m, h, 2, generator=gen, dtype=torch.float64) * 3.0
    a = torch.randn(n, m, h, 2, 2, generator=gen, dtype=torch.float64)
    cov = a @ a.transpose(-1, -2) + 0.1 * torch.eye(2, dtype=torch.float64)
    target = torch.randn(n, h, 2, generator=gen, dtype=torch.float64) * 3.0
    return pi, mean, cov, target


def _scipy_nll(pi: np.ndarray, mean: np.ndarray, cov: np.ndarray, target: np.ndarray) -> np.ndarray:
    n, m, h, _ = mean.shape
    out = np.empty((n, h))
    for i in range(n):
        for k in range(h):
            logs = [
                np.log(pi[i, j]) + multivariate_normal(mean[i, j, k], cov[i, j, k]).logpdf(target[i, k])
                for j in range(m)
            ]
            out[i, k] = -logsumexp(logs)
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mixture_nll_matches_scipy(seed: int) -> None:
    pi, mean, cov, target = _random_mixture(torch.Generator().manual_seed(seed))
    ours = mixture_nll(pi, mean, cov, target).numpy()
    ref = _scipy_nll(pi.numpy(), mean.numpy(), cov.numpy(), target.numpy())
    np.testing.assert_allclose(ours, ref, rtol=1e-10, atol=1e-10)


def test_mixture_nll_float32_stays_finite_far_from_every_component() -> None:
    pi = torch.tensor([[0.5, 0.5]])
    mean = torch.zeros(1, 2, 1, 2)
    cov = torch.eye(2).expand(1, 2, 1, 2, 2) * 1e-4
    target = torch.full((1, 1, 2), 50.0)  # each density underflows to 0 in float32
    nll = mixture_nll(pi, mean, cov, target)
    expected = math.log(2 * math.pi) + 0.5 * math.log(1e-8) + 0.5 * (2 * 50.0**2) / 1e-4
    assert torch.isfinite(nll).all()
    assert nll.item() == pytest.approx(expected, rel=1e-5)


def test_masked_step_sum_by_hand() -> None:
    values = torch.tensor([[1.0, 2.0, 3.0], [5.0, float("nan"), float("inf")]])
    mask = torch.tensor([[True, True, False], [True, False, False]])
    # step 0: (1 + 5) / 2 = 3; step 1: 2 / 1 = 2; step 2: nobody -> 0
    assert masked_step_sum(values, mask).item() == pytest.approx(5.0)


def test_nll_loss_gradient_ignores_masked_steps() -> None:
    pi, mean, cov, target = _random_mixture(torch.Generator().manual_seed(3), n=2, m=2, h=3)
    mean.requires_grad_(True)
    mask = torch.tensor([[True, True, False], [True, True, True]])
    nll_loss(pi, mean, cov, target, mask).backward()
    assert mean.grad is not None
    assert torch.all(mean.grad[0, :, 2] == 0)
    assert torch.all(mean.grad[0, :, :2] != 0)


def _ewta_example() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    # one agent, 4 components at constant offsets 3, 1, 2, 5 m from a target at the origin, 2 steps
    offsets = torch.tensor([3.0, 1.0, 2.0, 5.0])
    mean = torch.zeros(1, 4, 2, 2)
    mean[0, :, :, 0] = offsets[:, None]
    return mean, torch.zeros(1, 2, 2), torch.ones(1, 2, dtype=torch.bool)


def test_component_errors_by_hand() -> None:
    mean, target, mask = _ewta_example()
    torch.testing.assert_close(component_errors(mean, target, mask), torch.tensor([[3.0, 1.0, 2.0, 5.0]]))


@pytest.mark.parametrize(
    ("k", "expected", "winners"), [(1, 1.0, [1]), (2, 1.5, [1, 2]), (4, 2.75, [0, 1, 2, 3])]
)
def test_ewta_selects_the_best_components(k: int, expected: float, winners: list[int]) -> None:
    mean, target, mask = _ewta_example()
    mean.requires_grad_(True)
    loss = ewta_loss(mean, target, mask, k)
    assert loss.item() == pytest.approx(expected)
    loss.backward()
    assert mean.grad is not None
    moved = [j for j in range(4) if mean.grad[0, j].abs().sum() > 0]
    assert moved == winners


def test_ewta_rejects_bad_k() -> None:
    mean, target, mask = _ewta_example()
    with pytest.raises(ValueError, match=r"k must lie in \[1, 4\]"):
        ewta_loss(mean, target, mask, 5)


def test_wrap_angle() -> None:
    a = torch.tensor([0.0, 3 * math.pi / 2, -3 * math.pi / 2, 2 * math.pi + 0.1])
    torch.testing.assert_close(wrap_angle(a), torch.tensor([0.0, -math.pi / 2, math.pi / 2, 0.1]))


def test_kinematics_loss_uses_wrapped_yaw_on_best_component() -> None:
    kin = torch.zeros(1, 2, 1, 7)
    kin[0, 0, 0, :2] = torch.tensor([10.0, 0.0])  # far component, large yaw error: must be ignored
    kin[0, 0, 0, 6] = 0.0
    kin[0, 1, 0, 2] = 3.0  # best component: speed 3, yaw pi - 0.1
    kin[0, 1, 0, 6] = math.pi - 0.1
    target = torch.zeros(1, 1, 7)
    target[0, 0, 2] = 2.5  # speed 2.5 -> smooth-L1(0.5) = 0.125
    target[0, 0, 6] = -math.pi + 0.1  # wrapped yaw error 0.2 -> smooth-L1 = 0.02
    mean = kin[..., :2]
    loss = kinematics_loss(kin, mean, target, torch.ones(1, 1, dtype=torch.bool))
    assert loss.item() == pytest.approx(0.125 + 0.02, rel=1e-5)


def test_schedule_phases() -> None:
    sched = LossSchedule(epochs=32, components=8, teacher_forcing=0.5, kinematics_weight=0.3)
    # E // 8 = 4 EWTA epochs: k from 8 down to 1
    assert [sched.at(e).ewta_k for e in range(4)] == [8, 6, 3, 1]
    assert all(sched.at(e).nll_weight == 0.0 and sched.at(e).kinematics_weight == 0.0 for e in range(4))
    # blend until E // 4 = 8: w = 1 - (e - 3) / 5
    blend = [sched.at(e) for e in range(4, 8)]
    assert [w.ewta_weight for w in blend] == pytest.approx([0.8, 0.6, 0.4, 0.2])
    assert all(w.ewta_weight + w.nll_weight == pytest.approx(1.0) and w.ewta_k == 1 for w in blend)
    late = sched.at(8)
    assert late == LossWeights(None, 0.0, 1.0, 0.3, pytest.approx(0.25))
    # teacher forcing decays linearly to 0 at E // 2
    assert sched.at(0).teacher_forcing == 0.5
    assert sched.at(16).teacher_forcing == 0.0 and sched.at(31).teacher_forcing == 0.0


def test_schedule_validation() -> None:
    with pytest.raises(ValueError, match="teacher_forcing"):
        LossSchedule(epochs=10, teacher_forcing=1.5)
    with pytest.raises(ValueError, match="must not exceed"):
        LossSchedule(epochs=10, ewta_epochs=5, blend_epochs=3)


def test_training_loss_combines_terms() -> None:
    pi, mean, cov, target = _random_mixture(torch.Generator().manual_seed(4), n=3, m=2, h=3)
    kin = torch.cat([mean, torch.zeros(*mean.shape[:-1], 5, dtype=mean.dtype)], dim=-1)
    target_kin = torch.cat([target, torch.zeros(*target.shape[:-1], 5, dtype=target.dtype)], dim=-1)
    mask = torch.ones(3, 3, dtype=torch.bool)
    weights = LossWeights(
        ewta_k=1, ewta_weight=0.25, nll_weight=0.75, kinematics_weight=0.5, teacher_forcing=0.0
    )
    loss, parts = training_loss(pi, mean, cov, kin, target_kin, mask, weights)
    expected = (
        0.25 * ewta_loss(mean, target, mask, 1)
        + 0.75 * nll_loss(pi, mean, cov, target, mask)
        + 0.5 * kinematics_loss(kin, mean, target_kin, mask)
    )
    assert loss.item() == pytest.approx(expected.item())
    assert set(parts) == {"ewta", "nll", "kinematics"}


def test_mode_loss_is_the_cross_entropy_of_the_best_component() -> None:
    # agent 0's closest component is 1, agent 1's is 0; agent 2 has no observed step
    target = torch.zeros(3, 2, 2)
    mean = torch.stack([torch.full((3, 2, 2), 3.0), torch.full((3, 2, 2), 1.0)], dim=1)
    mean[1, 0] = 0.5
    pi = torch.tensor([[0.8, 0.2], [0.6, 0.4], [0.5, 0.5]], requires_grad=True)
    mask = torch.tensor([[True, True], [True, False], [False, False]])
    loss = mode_loss(pi, mean, target, mask)
    assert loss.item() == pytest.approx(-(math.log(0.2) + math.log(0.6)) / 2)
    loss.backward()
    assert pi.grad is not None and torch.equal(pi.grad[2], torch.zeros(2))  # unobserved: no gradient
    assert pi.grad[0, 1] < 0 and pi.grad[0, 0] == 0  # only the best component's weight is pushed up


def test_training_loss_adds_the_mode_term_with_its_weight() -> None:
    pi, mean, cov, target = _random_mixture(torch.Generator().manual_seed(5), n=4, m=3, h=3)
    kin = torch.cat([mean, torch.zeros(*mean.shape[:-1], 5, dtype=mean.dtype)], dim=-1)
    target_kin = torch.cat([target, torch.zeros(*target.shape[:-1], 5, dtype=target.dtype)], dim=-1)
    mask = torch.ones(4, 3, dtype=torch.bool)
    weights = LossWeights(None, 0.0, 1.0, 0.0, 0.0, mode_weight=2.0)
    loss, parts = training_loss(pi, mean, cov, kin, target_kin, mask, weights)
    expected = nll_loss(pi, mean, cov, target, mask) + 2.0 * mode_loss(pi, mean, target, mask)
    assert loss.item() == pytest.approx(expected.item())
    assert set(parts) == {"nll", "mode"}


def test_schedule_adds_the_mode_term_with_the_nll() -> None:
    sched = LossSchedule(epochs=16, mode_weight=1.5)
    assert sched.at(0).mode_weight == 0.0 and sched.at(15).mode_weight == 1.5  # EWTA first, then on
    assert LossSchedule(epochs=16).at(15).mode_weight == 0.0  # the paper's losses by default
    with pytest.raises(ValueError, match="mode_weight"):
        LossSchedule(epochs=16, mode_weight=-1.0)
