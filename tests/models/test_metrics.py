"""Metrics: hand-computed values on a small example, partial futures, streaming accumulation."""

from __future__ import annotations

import math

import pytest
import torch

from mtpgo.models.metrics import METRICS, MetricAccumulator, agent_metrics

torch.set_num_threads(1)

LOG_2PI = math.log(2 * math.pi)


def _example() -> tuple[torch.Tensor, ...]:
    """Two agents, M = 2, H = 3; both components of an agent share their means (NLL by hand).

    Agent 0: best component 1 (pi 0.7), means (1,0) (2,0) (3,0), truth (1,0) (2,1) (3,4), cov I.
      errors 0, 1, 4; path errors 0, 1, sqrt(2); NLL log(2 pi) + e^2 / 2.
    Agent 1: best component 0 (pi 0.9), means (0,0) (0,1) (0,2), truth (0,0) (0,0) and unobserved,
      cov 4 I. errors 0, 1; path errors 0, 1; NLL log(2 pi) + log 4 + e^2 / 8.
    """
    pi = torch.tensor([[0.3, 0.7], [0.9, 0.1]])
    mean = torch.zeros(2, 2, 3, 2)
    mean[0, :, :, 0] = torch.tensor([1.0, 2.0, 3.0])
    mean[1, :, :, 1] = torch.tensor([0.0, 1.0, 2.0])
    cov = torch.eye(2).repeat(2, 2, 3, 1, 1)
    cov[1] *= 4.0
    target = torch.tensor([[[1.0, 0.0], [2.0, 1.0], [3.0, 4.0]], [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]])
    mask = torch.tensor([[True, True, True], [True, True, False]])
    return pi, mean, cov, target, mask


def test_agent_metrics_by_hand() -> None:
    am = agent_metrics(*_example())
    torch.testing.assert_close(am.ade, torch.tensor([5.0 / 3.0, 0.5]))
    torch.testing.assert_close(am.fde, torch.tensor([4.0, 0.0]))
    torch.testing.assert_close(am.mr, torch.tensor([1.0, 0.0]))
    torch.testing.assert_close(am.apde, torch.tensor([(1.0 + math.sqrt(2.0)) / 3.0, 0.5]))
    anll0 = LOG_2PI + (0.0 + 0.5 + 8.0) / 3.0
    anll1 = LOG_2PI + math.log(4.0) + (0.0 + 1.0 / 8.0) / 2.0
    torch.testing.assert_close(am.anll, torch.tensor([anll0, anll1]))
    torch.testing.assert_close(am.fnll, torch.tensor([LOG_2PI + 8.0, 0.0]))
    assert am.observed.tolist() == [True, True]
    assert am.final.tolist() == [True, False]


def test_accumulator_counts_partial_futures_as_documented() -> None:
    acc = MetricAccumulator()
    acc.update(*_example())
    out = acc.compute()
    assert out["agents"] == 2 and out["final_agents"] == 1
    assert out["ade"] == pytest.approx((5.0 / 3.0 + 0.5) / 2)
    assert out["fde"] == pytest.approx(4.0)  # agent 1 left the scene: not counted
    assert out["mr"] == pytest.approx(1.0)
    assert out["apde"] == pytest.approx(((1.0 + math.sqrt(2.0)) / 3.0 + 0.5) / 2)
    anll0 = LOG_2PI + 8.5 / 3.0
    anll1 = LOG_2PI + math.log(4.0) + 1.0 / 16.0
    assert out["anll"] == pytest.approx((anll0 + anll1) / 2)
    assert out["fnll"] == pytest.approx(LOG_2PI + 8.0)


def test_miss_rate_threshold_is_strict_two_metres() -> None:
    pi = torch.ones(2, 1)
    mean = torch.zeros(2, 1, 1, 2)
    target = torch.tensor([[[2.0, 0.0]], [[2.001, 0.0]]])
    cov = torch.eye(2).repeat(2, 1, 1, 1, 1)
    am = agent_metrics(pi, mean, cov, target, torch.ones(2, 1, dtype=torch.bool))
    assert am.mr.tolist() == [0.0, 1.0]


def test_agent_without_observed_future_counts_nowhere() -> None:
    pi, mean, cov, target, mask = _example()
    mask = mask.clone()
    mask[1] = False
    acc = MetricAccumulator()
    acc.update(pi, mean, cov, target, mask)
    out = acc.compute()
    assert out["agents"] == 1
    assert out["ade"] == pytest.approx(5.0 / 3.0)


def test_accumulator_streams_batches_and_agent_mask() -> None:
    pi, mean, cov, target, mask = _example()
    acc = MetricAccumulator()
    acc.update(pi[:1], mean[:1], cov[:1], target[:1], mask[:1])
    acc.update(pi[1:], mean[1:], cov[1:], target[1:], mask[1:])
    whole = MetricAccumulator()
    whole.update(pi, mean, cov, target, mask)
    assert acc.compute() == pytest.approx(whole.compute())

    only_first = MetricAccumulator()
    only_first.update(pi, mean, cov, target, mask, agent_mask=torch.tensor([True, False]))
    assert only_first.compute()["ade"] == pytest.approx(5.0 / 3.0)
    assert only_first.compute()["agents"] == 1


def test_empty_accumulator_gives_nan() -> None:
    out = MetricAccumulator().compute()
    assert all(math.isnan(out[name]) for name in METRICS)
    assert out["agents"] == 0
