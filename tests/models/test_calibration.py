"""Post-hoc calibration: plain-typed storage, application (means untouched), fitting, checkpoints."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from mtpgo.models import coverage_fit
from mtpgo.models.build import CheckpointError, build_model, load_checkpoint, save_checkpoint
from mtpgo.models.calibration import (
    ANLL_METHOD,
    CALIBRATION_METHOD,
    Calibration,
    apply_calibration,
    fit_calibration,
    log_det,
    step_nll,
    transform_cov,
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


_Batch = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]  # pi, mean, cov, y, mask


def _unit_batch(n: int, stds: tuple[float, ...], seed: int) -> list[_Batch]:
    gen, h = torch.Generator().manual_seed(seed), len(stds)
    mean, cov = torch.zeros(n, 1, h, 2), torch.eye(2).expand(n, 1, h, 2, 2).clone()
    target = torch.randn(n, h, 2, generator=gen) * torch.tensor(stds)[:, None]
    return [(torch.ones(n, 1), mean, cov, target, torch.ones(n, h, dtype=torch.bool))]


def _coverage_stage(monkeypatch: pytest.MonkeyPatch, shift: list[float], size: list[float]) -> None:
    """Replace the coverage stage by stage one's log scales + ``shift`` and size exponents ``size``."""

    def fixed(*args: torch.Tensor) -> coverage_fit.CoverageFit:
        log_s = args[-1]
        zeros = torch.zeros(len(shift), dtype=log_s.dtype)
        return coverage_fit.CoverageFit(
            log_s + torch.tensor(shift, dtype=log_s.dtype), zeros + torch.tensor(size), zeros, {"agents": 1}
        )

    monkeypatch.setattr(coverage_fit, "fit_coverage", fixed)


@pytest.mark.parametrize("ruin", [math.log(1e4), math.log(8.0)])
def test_a_coverage_stage_over_its_anll_budget_is_blended_with_stage_one(
    monkeypatch: pytest.MonkeyPatch, ruin: float
) -> None:
    """Step 0 made 10^4 (worse than raw) or 8 times too wide (better than raw, over the budget)."""
    batch = _unit_batch(2000, (1.0, 2.0), seed=4)
    stage_one = fit_calibration(batch, coverage=False)
    _coverage_stage(monkeypatch, [ruin, 0.0], [0.0, 0.1])
    cal = fit_calibration(batch)
    weight = cal.fitted_on["coverage_fit"]["blend"]
    assert cal.method == CALIBRATION_METHOD and 0.0 < weight < 1.0
    before, one = cal.fitted_on["anll_before"], cal.fitted_on["anll_after_stage_one"]
    assert one == pytest.approx(stage_one.fitted_on["anll_after"])
    # within the budget (half of stage one's gain), and close to it: the largest blend that keeps it
    assert one < cal.fitted_on["anll_after"] <= 0.5 * (before + one) < before
    assert 0.5 * (before + one) - cal.fitted_on["anll_after"] < 1e-2 * (before - one)
    for k, (shift, g) in enumerate([(ruin, 0.0), (0.0, 0.1)]):
        assert math.log(cal.cov_scale[k]) == pytest.approx(math.log(stage_one.cov_scale[k]) + weight * shift)
        assert cal.size_exponent[k] == pytest.approx(weight * g)


def test_a_coverage_stage_within_its_budget_is_kept_whole(monkeypatch: pytest.MonkeyPatch) -> None:
    batch = _unit_batch(2000, (1.0, 2.0), seed=4)
    stage_one = fit_calibration(batch, coverage=False)
    _coverage_stage(monkeypatch, [0.05, -0.05], [0.0, 0.0])  # a little off the ANLL optimum
    cal = fit_calibration(batch)
    assert cal.fitted_on["coverage_fit"]["blend"] == 1.0
    shifted = (s * math.exp(d) for s, d in zip(stage_one.cov_scale, (0.05, -0.05), strict=True))
    assert cal.cov_scale == pytest.approx(tuple(shifted))


def test_a_coverage_stage_that_cannot_be_blended_leaves_stage_one(monkeypatch: pytest.MonkeyPatch) -> None:
    batch = _unit_batch(2000, (1.0, 2.0), seed=4)
    stage_one = fit_calibration(batch, coverage=False)
    _coverage_stage(monkeypatch, [math.inf, 0.0], [0.0, 0.0])  # not finite at any blend
    cal = fit_calibration(batch)
    assert cal.method == ANLL_METHOD and cal.cov_scale == stage_one.cov_scale
    assert cal.fitted_on["coverage_fit"]["kept"] is False and cal.fitted_on["coverage_fit"]["blend"] == 0.0


def _heavy_tailed(n: int, h: int, seed: int) -> _Batch:
    """Mixtures with a too-wide tenth of their weight (16x the core's variance) over right-sized cores.

    The size exponent cannot remove the tail without shrinking the large cores: at the ANLL optimum
    the 95 % region holds too much.
    """
    gen = torch.Generator().manual_seed(seed)
    core = torch.exp(3.0 * torch.rand(n, 1, h, generator=gen))
    cov = (torch.cat([core, 16.0 * core], 1)[..., None, None] * torch.eye(2)).double()
    pi = torch.tensor([[0.9, 0.1]], dtype=torch.float64).expand(n, 2)
    y = (torch.randn(n, h, 2, generator=gen) * core[:, 0, :, None].sqrt()).double()
    return pi, torch.zeros(n, 2, h, 2, dtype=torch.float64), cov, y, torch.ones(n, h, dtype=torch.bool)


def test_the_coverage_stage_stops_at_its_bands_where_the_levels_cost_anll(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    pi, mean, cov, y, mask = _heavy_tailed(1000, 2, seed=7)

    def fit_and_score() -> tuple[torch.Tensor, list[float]]:
        fit = coverage_fit.fit_coverage(pi, mean, cov, y, mask, torch.zeros(2, dtype=torch.float64))
        assert all(met >= 1 for met in fit.facts["bands_met"])  # the 95 % band at least
        new = transform_cov(cov, fit.log_scale, fit.size_exponent, fit.ref_log_det)
        levels = hpd_levels(
            pi.float(), mean.float(), new.float(), y.float(), torch.Generator().manual_seed(0)
        )
        held = [float((levels[:, k] <= a).double().mean()) for k in range(2) for a in (0.5, 0.95)]
        return step_nll(pi, mean, new, y, mask), held  # the same draws as the fit's: exact in-band

    banded, held = fit_and_score()
    for c50, c95 in zip(held[::2], held[1::2], strict=True):
        assert coverage_fit.OUTER_BAND[0] <= c50 <= coverage_fit.OUTER_BAND[1]
        assert coverage_fit.INNER_BAND[0] <= c95 <= coverage_fit.INNER_BAND[1]
    monkeypatch.setattr(coverage_fit, "OUTER_BAND", (0.49, 0.51))  # about the levels themselves
    monkeypatch.setattr(coverage_fit, "INNER_BAND", (0.945, 0.955))
    exact, held_exact = fit_and_score()
    assert held_exact[1::2] == pytest.approx([0.95] * 2, abs=0.006)
    assert bool((banded < exact).all())  # the bands cost less ANLL than the levels


def test_a_step_already_within_its_bands_keeps_the_anll_optimum() -> None:
    batch = _unit_batch(2500, (1.0, 2.0), seed=6)  # the raw Gaussians are right: s = 1, 4 is optimal
    pi, mean, cov, y, mask = (t.double() if t.is_floating_point() else t for t in batch[0])
    stage_one = fit_calibration(batch, coverage=False)
    log_s = torch.log(torch.tensor(stage_one.cov_scale, dtype=torch.float64))
    fit = coverage_fit.fit_coverage(pi, mean, cov, y, mask, log_s)
    assert fit.facts["bands_met"] == [2, 2]
    assert torch.allclose(fit.log_scale, log_s, atol=1e-3)  # (the size exponent is moot: equal sizes)


def test_the_blend_is_judged_at_its_bound_over_sites(monkeypatch: pytest.MonkeyPatch) -> None:
    batch = _unit_batch(2000, (1.0, 2.0), seed=4)
    _coverage_stage(monkeypatch, [math.log(8.0), 0.0], [0.0, 0.0])  # over the budget: blended
    pooled = fit_calibration(batch)
    twenty = fit_calibration(batch, sites=[torch.arange(2000) % 20])
    one = fit_calibration(batch, sites=[torch.zeros(2000, dtype=torch.long)])
    w = {k: c.fitted_on["coverage_fit"]["blend"] for k, c in (("pooled", pooled), ("20", twenty), ("1", one))}
    assert 0.0 < w["20"] < w["pooled"] < 1.0  # the spread over sites takes some of the budget
    assert w["1"] == w["pooled"]  # one site: no spread to judge
    assert twenty.fitted_on["coverage_fit"]["sites"] == 20
    assert twenty.fitted_on["anll_after"] < pooled.fitted_on["anll_after"]


def test_site_error_is_the_standard_error_of_site_means() -> None:
    from mtpgo.models.calibration import site_error

    means = torch.tensor([0.3, -0.1, 0.8, 0.0, 0.5], dtype=torch.float64)
    values, site = means.repeat_interleave(7), torch.arange(5).repeat_interleave(7)
    assert site_error(values, site) == pytest.approx(float(means.std() / math.sqrt(5)))
    assert site_error(values, torch.zeros(35, dtype=torch.long)) == 0.0 and site_error(values, None) == 0.0


def _temperature_stage(monkeypatch: pytest.MonkeyPatch, best: float) -> list[float]:
    """A coverage stage whose 50 % regions are right only for weights as flat as temperature ``best``.

    Stage one's scales, no size exponent; it reads the temperature of the weights it is given off their
    top weight (two components, raw weights 0.9 / 0.1) and returns the list of those it saw.
    """
    seen: list[float] = []

    def fake(pi: torch.Tensor, *args: torch.Tensor) -> coverage_fit.CoverageFit:
        log_s = args[-1]
        top = float(pi[0].max())  # = 1 / (1 + (1/9)^(1/T))
        seen.append(math.log(1 / 9) / math.log(1 / top - 1))
        h, zeros = len(log_s), torch.zeros(len(log_s), dtype=log_s.dtype)
        off = seen[-1] / best
        met, held = (2, 0.5) if abs(math.log(off)) < 0.2 else (1, 0.5 + 0.05 * (1 if off < 1 else -1))
        facts = {"bands_met": [met] * h, "held_50": [held] * h}
        return coverage_fit.CoverageFit(log_s, zeros, zeros, facts)

    monkeypatch.setattr(coverage_fit, "fit_coverage", fake)
    return seen


def _two_components(n: int, seed: int) -> _Batch:
    gen = torch.Generator().manual_seed(seed)
    pi = torch.tensor([[0.9, 0.1]]).expand(n, 2)
    mean = torch.stack([torch.zeros(n, 2, 2), torch.full((n, 2, 2), 3.0)], 1)
    cov = torch.eye(2).expand(n, 2, 2, 2, 2).clone()
    pick = torch.rand(n, generator=gen) < 0.25
    target = torch.randn(n, 2, 2, generator=gen) + torch.where(pick, 3.0, 0.0)[:, None, None]
    return [(pi, mean, cov, target, torch.ones(n, 2, dtype=torch.bool))]


@pytest.mark.parametrize("how", ["flatter", "sharper", "already"])
def test_the_coverage_stage_moves_the_temperature_where_the_50_percent_region_misses(
    monkeypatch: pytest.MonkeyPatch, how: str
) -> None:
    """Stage one's T first; then T x 1.5, 2.25, ... (or / them) until the 50 % regions are met."""
    from mtpgo.models.calibration import TEMPERATURE_FACTORS

    batch = _two_components(3000, seed=2)
    one = fit_calibration(batch, coverage=False).temperature
    factor = {"flatter": TEMPERATURE_FACTORS[1], "sharper": 1 / TEMPERATURE_FACTORS[0], "already": 1.0}[how]
    seen = _temperature_stage(monkeypatch, one * factor)
    cal = fit_calibration(batch)
    assert seen[0] == pytest.approx(one, rel=1e-4)
    assert cal.temperature == pytest.approx(one * factor, rel=1e-4)
    tried = cal.fitted_on["coverage_fit"].get("temperatures")
    if how == "already":
        assert len(seen) == 1 and tried is None
        return
    expected = [one * f for f in ((1.0, 1.5, 2.25) if how == "flatter" else (1.0, 1 / 1.5))]
    assert seen == pytest.approx(expected, rel=1e-4)
    assert [t["temperature"] for t in tried] == pytest.approx(expected, rel=1e-4)
    assert [t["both_bands"] for t in tried] == [0] * (len(expected) - 1) + [2]


def test_the_coverage_stage_anll_shares_are_those_of_the_transformed_covariances() -> None:
    # the golden sections' ANLL shares come from distances and determinants computed once
    gen = torch.Generator().manual_seed(4)
    pi = torch.softmax(torch.randn(300, 3, generator=gen, dtype=torch.float64), -1)
    mean = torch.randn(300, 3, 5, 2, generator=gen, dtype=torch.float64)
    root = torch.randn(300, 3, 5, 2, 2, generator=gen, dtype=torch.float64)
    cov = root @ root.transpose(-1, -2) + 0.05 * torch.eye(2, dtype=torch.float64)
    target = mean[:, 0] + torch.randn(300, 5, 2, generator=gen, dtype=torch.float64)
    mask = torch.rand(300, 5, generator=gen) > 0.3
    ref = log_det(cov).mean((0, 1))
    shares = coverage_fit._step_nll(pi, mean, cov, target, mask, ref)
    for log_s, size in ((0.0, 0.0), (1.5, -0.75), (-2.0, 0.5)):
        ls, g = torch.full((5,), log_s, dtype=torch.float64), torch.full((5,), size, dtype=torch.float64)
        want = step_nll(pi, mean, transform_cov(cov, ls, g, ref), target, mask)
        torch.testing.assert_close(shares(ls, g), want, rtol=1e-12, atol=1e-12)
