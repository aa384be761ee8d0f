"""Post-hoc calibration: plain-typed storage, application (means untouched), fitting, checkpoints."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from mtpgo.models.build import CheckpointError, build_model, load_checkpoint, save_checkpoint
from mtpgo.models.calibration import (
    ANLL_METHOD,
    CALIBRATION_METHOD,
    Calibration,
    apply_calibration,
    fit_calibration,
    log_det,
)
from mtpgo.models.config import ModelConfig
from mtpgo.models.uncertainty import hpd_levels


def _fitted(h: int = 3) -> Calibration:
    return Calibration(tuple(1.0 + i for i in range(h)), 1.7, CALIBRATION_METHOD, {"split": "val"})


def _sized(h: int = 3) -> Calibration:
    return Calibration(
        tuple(1.0 + i for i in range(h)), 1.7, CALIBRATION_METHOD, {"split": "val"},
        size_exponent=tuple(-0.1 * i for i in range(h)), ref_log_det=(0.5,) * h,
    )  # fmt: skip


def test_round_trip_and_bad_values() -> None:
    cal = _fitted()
    assert Calibration.from_dict(cal.to_dict(), 3) == cal
    assert Calibration.from_dict(_sized().to_dict(), 3) == _sized()
    version_one = {k: v for k, v in cal.to_dict().items() if k not in ("size_exponent", "ref_log_det")}
    old = Calibration.from_dict(version_one | {"version": 1}, 3)  # what earlier checkpoints hold
    assert old == cal and not old.sized and _sized().sized
    with pytest.raises(ValueError, match="size_exponent has 2 values, cov_scale 3"):
        Calibration((1.0,) * 3, size_exponent=(0.0, 0.0), ref_log_det=(0.0, 0.0))
    with pytest.raises(ValueError, match="ref_log_det has 0 values, cov_scale 1"):
        Calibration((1.0,), size_exponent=(0.1,))
    assert not Calibration.identity(3).fitted and cal.fitted
    with pytest.raises(ValueError, match="version"):
        Calibration.from_dict(cal.to_dict() | {"version": 99}, 3)
    with pytest.raises(ValueError, match="3 cov_scale values, the model 25"):
        Calibration.from_dict(cal.to_dict(), 25)
    with pytest.raises(ValueError, match="temperature"):
        Calibration((1.0,), temperature=0.0)
    with pytest.raises(ValueError, match="cov_scale"):
        Calibration((1.0, -2.0))


def test_apply_scales_covariances_and_keeps_the_weight_order() -> None:
    pi = torch.tensor([[0.6, 0.3, 0.1]])
    cov = torch.eye(2).expand(1, 3, 3, 2, 2)
    new_pi, new_cov = apply_calibration(_fitted(), pi, cov)
    assert torch.allclose(new_cov[0, :, 2], 3.0 * cov[0, :, 2])
    assert torch.allclose(new_pi.sum(1), torch.ones(1))
    assert new_pi.argsort(1).tolist() == pi.argsort(1).tolist()
    assert new_pi[0, 0] < pi[0, 0]  # T > 1 flattens the weights
    same_pi, same_cov = apply_calibration(Calibration.identity(3), pi, cov)
    assert same_pi is pi and same_cov is cov
    with pytest.raises(ValueError, match="3 steps, cov has 25"):
        apply_calibration(_fitted(), pi, torch.eye(2).expand(1, 3, 25, 2, 2))


def test_size_exponent_scales_each_component_by_its_size() -> None:
    pi = torch.tensor([[0.5, 0.5]])
    cov = torch.stack([torch.eye(2), 4.0 * torch.eye(2)]).reshape(1, 2, 1, 2, 2)
    ref = 2.0 * math.log(2.0)  # det of the 2 I between them
    flat = Calibration((3.0,), 1.0, CALIBRATION_METHOD, size_exponent=(-1.0,), ref_log_det=(ref,))
    _, out = apply_calibration(flat, pi, cov)  # g = -1: every component gets the same size, s e^(ref/2)
    assert torch.allclose(out[0, :, 0], 6.0 * torch.eye(2).expand(2, 2, 2))
    plain = Calibration((3.0,), 1.0, CALIBRATION_METHOD, size_exponent=(0.0,), ref_log_det=(ref,))
    assert torch.allclose(apply_calibration(plain, pi, cov)[1], 3.0 * cov)  # g = 0: a plain scale
    near = torch.tensor([[1.0, 1.0 - 1e-9], [1.0 - 1e-9, 1.0]])  # det rounds to <= 0 in float32
    assert torch.isfinite(log_det(near.float())) and log_det(near.float()) < -10


def _coverage(
    cal: Calibration, pi: torch.Tensor, mean: torch.Tensor, cov: torch.Tensor, y: torch.Tensor
) -> list[float]:
    new_pi, new_cov = apply_calibration(cal, pi, cov)
    levels = hpd_levels(new_pi, mean, new_cov, y, torch.Generator().manual_seed(0))  # exact: one component
    return [float((levels <= a).double().mean()) for a in (0.5, 0.95)]


def test_fit_matches_both_levels_where_a_scale_alone_cannot() -> None:
    gen = torch.Generator().manual_seed(3)
    n, h = 6000, 2
    size = torch.exp(4.0 * torch.rand(n, 1, h, generator=gen))  # predicted variances over e^4
    cov = size[..., None, None] * torch.eye(2)
    mean = torch.zeros(n, 1, h, 2)
    # the truth's variance grows as the square root of the predicted one: the sizes are too spread
    y = torch.randn(n, h, 2, generator=gen) * size[:, 0, :, None] ** 0.25
    pi, mask = torch.ones(n, 1), torch.ones(n, h, dtype=torch.bool)
    fit, scale_only = (
        fit_calibration([(pi[:3000], mean[:3000], cov[:3000], y[:3000], mask[:3000])], coverage=c)
        for c in (True, False)
    )
    assert fit.method == CALIBRATION_METHOD and scale_only.method == ANLL_METHOD and not scale_only.sized
    assert fit.size_exponent == pytest.approx((-0.5, -0.5), abs=0.2)  # the 50 % level is flat near it
    assert fit.fitted_on["anll_after"] < fit.fitted_on["anll_before"]
    held, fresh = (
        _coverage(fit, pi[3000:], mean[3000:], cov[3000:], y[3000:]),
        _coverage(scale_only, pi[3000:], mean[3000:], cov[3000:], y[3000:]),
    )
    assert held == pytest.approx([0.5, 0.95], abs=0.025)  # on agents the fit never saw
    assert abs(fresh[0] - 0.5) > 0.04 or abs(fresh[1] - 0.95) > 0.02


def test_fit_recovers_a_known_scale_and_lowers_the_anll() -> None:
    gen = torch.Generator().manual_seed(0)
    n, h = 3000, 4
    pi = torch.ones(n, 1)
    mean = torch.randn(n, 1, h, 2, generator=gen)
    cov = torch.eye(2).expand(n, 1, h, 2, 2).clone()
    true_scale = torch.tensor([1.0, 2.0, 4.0, 8.0])
    target = mean[:, 0] + torch.randn(n, h, 2, generator=gen) * true_scale.sqrt()[:, None]
    cal = fit_calibration([(pi, mean, cov, target, torch.ones(n, h, dtype=torch.bool))], {"split": "val"})
    assert cal.fitted and cal.fitted_on["split"] == "val"
    assert torch.allclose(torch.tensor(cal.cov_scale), true_scale, rtol=0.1)
    assert cal.fitted_on["anll_after"] < cal.fitted_on["anll_before"]


def test_fit_on_an_even_share_of_many_agents_finds_the_same_scale() -> None:
    gen = torch.Generator().manual_seed(2)
    n, h = 4000, 2
    mean = torch.randn(n, 1, h, 2, generator=gen)
    cov = torch.eye(2).expand(n, 1, h, 2, 2).clone()
    target = mean[:, 0] + torch.randn(n, h, 2, generator=gen) * torch.tensor([1.0, 3.0])[:, None]
    batch = [(torch.ones(n, 1), mean, cov, target, torch.ones(n, h, dtype=torch.bool))]
    full, share = fit_calibration(batch, max_agents=None), fit_calibration(batch, max_agents=1000)
    assert (full.fitted_on["agents_fitted"], share.fitted_on["agents_fitted"]) == (4000, 1000)
    assert share.fitted_on["agents"] == 4000
    assert torch.allclose(torch.tensor(share.cov_scale), torch.tensor(full.cov_scale), rtol=0.15)
    assert torch.allclose(torch.tensor(share.cov_scale), torch.tensor([1.0, 9.0]), rtol=0.2)


def test_fit_keeps_the_identity_when_nothing_improves() -> None:
    gen = torch.Generator().manual_seed(1)
    n = 2000
    mean = torch.zeros(n, 1, 1, 2)
    cov = torch.eye(2).expand(n, 1, 1, 2, 2)
    target = torch.randn(n, 1, 2, generator=gen)
    target = target / target.norm(dim=-1, keepdim=True) * 2**0.5  # E|d|^2 = 2: scale 1 is optimal
    cal = fit_calibration([(torch.ones(n, 1), mean, cov, target, torch.ones(n, 1, dtype=torch.bool))])
    assert cal.cov_scale[0] == pytest.approx(1.0, abs=1e-3)
    with pytest.raises(ValueError, match="no agent"):
        fit_calibration(
            [(torch.ones(1, 1), mean[:1], cov[:1], target[:1], torch.zeros(1, 1, dtype=torch.bool))]
        )


def test_checkpoint_stores_calibration_and_old_files_load_identity(tmp_path: Path) -> None:
    model = build_model(ModelConfig(dataset="round", motion="2xi", hidden=8, components=2))
    model.calibration = _fitted(25)
    save_checkpoint(tmp_path / "m.pt", model)
    loaded, _ = load_checkpoint(tmp_path / "m.pt")
    assert loaded.calibration == model.calibration
    payload = torch.load(tmp_path / "m.pt", weights_only=True)
    del payload["calibration"]  # what checkpoints written before calibration look like
    torch.save(payload, tmp_path / "old.pt")
    old, _ = load_checkpoint(tmp_path / "old.pt")
    assert old.calibration == Calibration.identity(25)
    payload["calibration"] = {"version": 1, "cov_scale": [1.0]}
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="invalid calibration"):
        load_checkpoint(tmp_path / "bad.pt")


def test_steps_the_coverage_stage_makes_worse_fall_back_to_the_anll_scale(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import mtpgo.models.coverage_fit as coverage_fit

    gen = torch.Generator().manual_seed(4)
    n, h = 2000, 2
    mean, cov = torch.zeros(n, 1, h, 2), torch.eye(2).expand(n, 1, h, 2, 2).clone()
    target = torch.randn(n, h, 2, generator=gen) * torch.tensor([1.0, 2.0])[:, None]
    batch = [(torch.ones(n, 1), mean, cov, target, torch.ones(n, h, dtype=torch.bool))]

    def ruinous(*args: torch.Tensor) -> coverage_fit.CoverageFit:
        log_s = args[-1]  # stage one's scales; step 0 made 10^4 times too wide
        bad = log_s + torch.tensor([math.log(1e4), 0.0], dtype=log_s.dtype)
        zeros = torch.zeros(h, dtype=log_s.dtype)
        return coverage_fit.CoverageFit(bad, zeros + torch.tensor([0.0, 0.1]), zeros, {"agents": n})

    monkeypatch.setattr(coverage_fit, "fit_coverage", ruinous)
    cal = fit_calibration(batch)
    stage_one = fit_calibration(batch, coverage=False)
    assert (
        cal.method == CALIBRATION_METHOD and cal.fitted_on["coverage_fit"]["steps_with_stage_one_scale"] == 1
    )
    assert cal.cov_scale[0] == pytest.approx(stage_one.cov_scale[0]) and cal.size_exponent == pytest.approx(
        (0.0, 0.1)
    )
    assert cal.fitted_on["anll_after"] < cal.fitted_on["anll_before"]


def test_only_the_fewest_steps_that_restore_the_anll_fall_back(monkeypatch: pytest.MonkeyPatch) -> None:
    """Step 0 ruined, step 1 a little worse than raw, step 2 much better: only step 0 falls back."""
    import mtpgo.models.coverage_fit as coverage_fit

    gen = torch.Generator().manual_seed(5)
    n, h = 2000, 3
    mean, cov = torch.zeros(n, 1, h, 2), torch.eye(2).expand(n, 1, h, 2, 2).clone()
    target = torch.randn(n, h, 2, generator=gen) * torch.tensor([1.0, 2.0, 2.0])[:, None]
    batch = [(torch.ones(n, 1), mean, cov, target, torch.ones(n, h, dtype=torch.bool))]
    stage_one = fit_calibration(batch, coverage=False)
    tight = math.log(0.8 / stage_one.cov_scale[1])  # step 1 at 0.8 x the raw variance: worse than raw

    def mixed(*args: torch.Tensor) -> coverage_fit.CoverageFit:
        log_s = args[-1]
        bad = log_s + torch.tensor([math.log(1e4), tight, 0.0], dtype=log_s.dtype)
        zeros = torch.zeros(h, dtype=log_s.dtype)
        return coverage_fit.CoverageFit(bad, zeros + torch.tensor([0.0, 0.1, 0.2]), zeros, {"agents": n})

    monkeypatch.setattr(coverage_fit, "fit_coverage", mixed)
    cal = fit_calibration(batch)
    assert cal.method == CALIBRATION_METHOD
    assert cal.fitted_on["coverage_fit"]["steps_with_stage_one_scale"] == 1
    assert cal.cov_scale[0] == pytest.approx(stage_one.cov_scale[0]) and cal.size_exponent[0] == 0.0
    assert cal.cov_scale[1] == pytest.approx(0.8) and cal.size_exponent[1:] == pytest.approx((0.1, 0.2))
    assert cal.fitted_on["anll_after"] < cal.fitted_on["anll_before"]
