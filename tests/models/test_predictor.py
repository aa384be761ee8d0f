"""The MTP-GO model over every motion model x solver: shapes, SPD covariances, gradients, clamping,
graph isolation between scenes, no use of the ground-truth future, baselines, tracing."""

from __future__ import annotations

import math
import warnings
from typing import Any

import pytest
import torch
from torch import Tensor

from mtpgo.models.build import build_model
from mtpgo.models.losses import kinematics_loss, nll_loss
from mtpgo.models.motion import MOTION_MODELS
from mtpgo.models.predictor import MTPGO, Prediction
from mtpgo.models.random_scenes import random_batch
from mtpgo.models.solvers import SOLVERS, TABLEAUS
from mtpgo.scene import DT, HISTORY_STEPS, HORIZON_STEPS

torch.set_num_threads(1)

HIST = 6
TINY: dict[str, Any] = {"hidden": 8, "components": 3, "history_steps": HIST}


def _tiny(motion: str, solver: str = "rk4", **extra: Any) -> MTPGO:
    torch.manual_seed(0)
    return build_model({"motion": motion, "solver": solver, **TINY, **extra})


def _check_prediction(pred: Prediction, n: int, m: int, h: int = HORIZON_STEPS) -> None:
    assert pred.pi.shape == (n, m)
    assert pred.mean.shape == (n, m, h, 2)
    assert pred.cov.shape == (n, m, h, 2, 2)
    assert pred.kin.shape == (n, m, h, 7)
    for t in pred:
        assert torch.isfinite(t).all()
    torch.testing.assert_close(pred.pi.sum(1), torch.ones(n))
    torch.testing.assert_close(pred.cov, pred.cov.transpose(-1, -2))
    assert (torch.linalg.eigvalsh(pred.cov.double()) > 0).all()


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("motion", list(MOTION_MODELS))
def test_every_motion_model_and_solver_runs_and_trains(motion: str, solver: str) -> None:
    model = _tiny(motion, solver)
    batch = random_batch(0, agents=(3, 4, 1))
    pred = model(batch)
    _check_prediction(pred, batch.num_nodes, model.config.components)
    params = [(name, p) for name, p in model.named_parameters() if p.requires_grad]
    if not MOTION_MODELS[motion].learnable:
        assert params == []
        return
    loss = nll_loss(pred.pi, pred.mean, pred.cov, batch.y[..., :2], batch.fut_mask)
    loss = loss + kinematics_loss(pred.kin, pred.mean, batch.y, batch.fut_mask)
    loss.backward()
    for name, p in params:
        assert p.grad is not None, f"{name} got no gradient"
        assert torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, f"{name} got a zero gradient"


@pytest.mark.parametrize("motion", list(MOTION_MODELS))
def test_inputs_are_clamped_to_the_bounds(motion: str, monkeypatch: pytest.MonkeyPatch) -> None:
    model = _tiny(motion).eval()
    seen: list[Tensor] = []
    original = model.motion.propagate

    def spy(state: Tensor, cov: Tensor, u: Tensor, *args: Any, **kwargs: Any) -> tuple[Tensor, Tensor]:
        seen.append(u.detach())
        return original(state, cov, u, *args, **kwargs)

    monkeypatch.setattr(model.motion, "propagate", spy)
    if model.decoder is not None:  # drive the raw inputs far beyond every bound, both signs
        m = model.config.components
        with torch.no_grad():
            model.decoder.head.bias[: 2 * m] = torch.tensor([1e4, -1e4] * m)
    with torch.no_grad():
        model(random_batch(1))
    bounds = model.motion.bounds
    u = torch.stack(seen)
    assert len(seen) == HORIZON_STEPS
    assert (u.abs() <= bounds).all()
    if model.decoder is not None:
        assert (u.abs().amax(dim=tuple(range(u.dim() - 1))) == bounds).all()  # the bounds are reached


@pytest.mark.parametrize("motion", ["1xi", "st", "node2"])
def test_scaled_inputs_are_a_reparametrisation(motion: str) -> None:
    """``scale_inputs``: u = b * z; dividing the head's u rows by b gives back the unscaled model."""
    plain, scaled = _tiny(motion, scale_inputs=False), _tiny(motion, scale_inputs=True)
    assert scaled.decoder is not None
    m, bounds = scaled.config.components, scaled.motion.bounds
    with torch.no_grad():
        for i in range(2):
            rows = slice(i * m, (i + 1) * m)  # head output (5, M): u1 then u2 rows
            scaled.decoder.head.weight[rows] /= bounds[i]
            scaled.decoder.head.bias[rows] /= bounds[i]
    batch = random_batch(4)
    with torch.no_grad():
        for a, b in zip(scaled.eval()(batch), plain.eval()(batch), strict=True):
            torch.testing.assert_close(a, b, rtol=1e-3, atol=1e-4)  # float32 rounding over 25 steps
    assert build_model({"motion": motion, **TINY}).config.scale_inputs  # the default


@pytest.mark.parametrize(
    ("motion", "baseline"), [("1xi", "cv"), ("2xi", "ca"), ("node1", "cv"), ("node2", "ca")]
)
def test_input_offset_makes_a_zero_output_keep_the_t0_velocity_or_acceleration(
    motion: str, baseline: str
) -> None:
    """``input_offset``: u = u0 + b z, so z = 0 is CV for 1XI (u0 = v0) and CA for 2XI (u0 = a0);
    NODE1's fields are relative to v0 and NODE2's to a0, so zero fields are CV and CA."""
    model = _tiny(motion, input_bounds=(1e3, 1e3)).double().eval()  # no clamping
    assert model.config.input_offset and model.decoder is not None
    m = model.config.components
    with torch.no_grad():
        model.decoder.head.weight[: 2 * m] = 0.0
        model.decoder.head.bias[: 2 * m] = 0.0
        for name, p in model.motion.named_parameters():  # NODE1: zero fields
            if ".out." in f".{name}":
                p.zero_()
    ref = build_model({"motion": baseline, "history_steps": HIST}).double().eval()
    batch = random_batch(3)
    batch.x = batch.x.double()
    with torch.no_grad():
        got, want = model(batch).mean, ref(batch).mean
    assert got.abs().amax() > 1.0  # the agents move
    torch.testing.assert_close(got, want.expand_as(got), rtol=0, atol=1e-9)
    plain = _tiny(motion, input_bounds=(1e3, 1e3), input_offset=False).double().eval()
    plain.load_state_dict(model.state_dict())
    with torch.no_grad():
        assert (plain(batch).mean - want).abs().amax() > 0.1  # without the offset z = 0 is u = 0


def test_input_offset_is_on_for_new_configs_and_off_for_old_checkpoints() -> None:
    from mtpgo.models.build import with_legacy_defaults
    from mtpgo.models.config import ModelConfig

    new = ModelConfig(motion="1xi")
    assert new.input_offset
    old = new.to_dict()
    del old["input_offset"]
    assert ModelConfig.from_dict(with_legacy_defaults(old)).input_offset is False
    assert ModelConfig.from_dict(with_legacy_defaults(new.to_dict())).input_offset is True
    for name in ("3xi", "cv", "ca"):  # jerk, and the baselines' ignored inputs
        assert MOTION_MODELS[name]().input_offset(torch.zeros(3, 7)) is None


@pytest.mark.parametrize("motion", ["cl", "ct", "uc", "st"])
def test_orientation_models_offset_by_the_acceleration_along_and_across_the_heading(motion: str) -> None:
    psi, a_long, a_lat = 0.7, 1.5, -0.4
    c, s = math.cos(psi), math.sin(psi)
    kin = torch.tensor([[5.0, 6.0, 10 * c, 10 * s, a_long * c - a_lat * s, a_long * s + a_lat * c, psi]])
    u0 = MOTION_MODELS[motion]().input_offset(kin)
    assert u0 is not None
    want = torch.tensor([[a_lat if motion == "cl" else 0.0, a_long]])  # only CL's u1 is an acceleration
    torch.testing.assert_close(u0, want)


def test_scenes_do_not_influence_each_other() -> None:
    model = _tiny("st").eval()
    batch = random_batch(2, agents=(3, 4, 2))
    other = batch.clone()
    sel = other.batch == 1
    other.x[sel] = other.x[sel] + torch.randn_like(other.x[sel])
    with torch.no_grad():
        a, b = model(batch), model(other)
    keep = batch.batch != 1
    for ta, tb in zip(a, b, strict=True):
        torch.testing.assert_close(ta[keep], tb[keep], rtol=1e-6, atol=1e-6)
    assert not torch.allclose(a.mean[sel], b.mean[sel])


def test_ground_truth_future_is_never_used_at_inference() -> None:
    model = _tiny("2xi").eval()
    batch = random_batch(3)
    other = batch.clone()
    other.y = torch.randn_like(other.y) * 50
    other.fut_mask = torch.zeros_like(other.fut_mask)
    with torch.no_grad():
        for ta, tb in zip(model(batch, teacher_forcing=1.0), model(other, teacher_forcing=1.0), strict=True):
            assert torch.equal(ta, tb)


def test_teacher_forcing_feeds_the_ground_truth_in_training() -> None:
    model = _tiny("2xi").train()
    batch = random_batch(4)
    free = model(batch)
    forced = model(batch, teacher_forcing=1.0)
    torch.testing.assert_close(free.pi, forced.pi)  # the encoder is untouched
    torch.testing.assert_close(free.mean[:, :, 0], forced.mean[:, :, 0])  # step 1 sees only t0
    assert not torch.allclose(free.mean[:, :, -1], forced.mean[:, :, -1])
    with pytest.raises(ValueError, match="needs y and fut_mask"):
        model.rollout(batch.x, batch.hist_mask, batch.batch, batch.length, batch.width, teacher_forcing=0.5)


def test_absent_history_steps_are_ignored() -> None:
    model = _tiny("2xi").eval()
    batch = random_batch(5)
    other = batch.clone()
    other.x = torch.where(batch.hist_mask[..., None], batch.x, torch.randn_like(batch.x) * 100)
    with torch.no_grad():
        for ta, tb in zip(model(batch), model(other), strict=True):
            assert torch.equal(ta, tb)


def test_wrong_history_length_is_rejected() -> None:
    model = _tiny("2xi")
    with pytest.raises(ValueError, match="expects 6 history steps"):
        model(random_batch(0, history=HIST + 1))


@pytest.mark.parametrize("solver", SOLVERS)
def test_constant_velocity_baseline_extrapolates(solver: str) -> None:
    model = build_model({"motion": "cv", "solver": solver, "history_steps": HIST})
    batch = random_batch(6)
    with torch.no_grad():
        pred = model(batch)
    _check_prediction(pred, batch.num_nodes, 1)
    t = torch.arange(1, HORIZON_STEPS + 1) * DT
    kin0 = batch.x[:, -1]
    expected = kin0[:, None, :2] + kin0[:, None, 2:4] * t[None, :, None]
    torch.testing.assert_close(pred.mean[:, 0], expected, rtol=1e-4, atol=1e-4)
    assert torch.equal(pred.pi, torch.ones_like(pred.pi))


@pytest.mark.parametrize("solver", [s for s in TABLEAUS if TABLEAUS[s].order >= 2])
def test_constant_acceleration_baseline_extrapolates(solver: str) -> None:
    model = build_model({"motion": "ca", "solver": solver, "history_steps": HIST})
    batch = random_batch(7)
    with torch.no_grad():
        pred = model(batch)
    t = (torch.arange(1, HORIZON_STEPS + 1) * DT)[None, :, None]
    kin0 = batch.x[:, -1]
    expected = kin0[:, None, :2] + kin0[:, None, 2:4] * t + 0.5 * kin0[:, None, 4:6] * t**2
    torch.testing.assert_close(pred.mean[:, 0], expected, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("motion", list(MOTION_MODELS))
def test_closed_form_and_autodiff_jacobians_give_the_same_prediction(motion: str) -> None:
    # float64: the linear models' closed path is one matrix product per step where the reference
    # runs the solver's stages, so in float32 the two differ by rounding (up to ~3e-5 m after 25 steps)
    batch = random_batch(8)
    for key in ("x", "length", "width"):
        batch[key] = batch[key].double()
    closed = _tiny(motion).double().eval()
    auto = _tiny(motion, jacobian="autodiff").double().eval()
    auto.load_state_dict(closed.state_dict())
    with torch.no_grad():
        for a, b in zip(closed(batch), auto(batch), strict=True):
            torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9)


def test_full_size_model() -> None:
    torch.manual_seed(0)
    model = build_model({"dataset": "round", "motion": "2xi", "solver": "rk4"}).eval()
    assert (model.config.hidden, model.config.components) == (64, 8)
    assert 100_000 < sum(p.numel() for p in model.parameters()) < 200_000  # the original: about 150k
    batch = random_batch(10, agents=(9, 6), history=HISTORY_STEPS["round"])
    with torch.no_grad():
        _check_prediction(model(batch), batch.num_nodes, 8)


@pytest.mark.parametrize(
    "motion",
    ["2xi", pytest.param("st", marks=pytest.mark.slow), pytest.param("node2", marks=pytest.mark.slow)],
)
def test_fixed_step_rollout_traces_and_generalises_to_other_batches(motion: str) -> None:
    model = _tiny(motion).eval()

    class Wrapper(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.model = model

        def forward(
            self, x: Tensor, hist: Tensor, batch: Tensor, length: Tensor, width: Tensor
        ) -> tuple[Tensor, ...]:
            return tuple(self.model.rollout(x, hist, batch, length, width))

    example, other = random_batch(11), random_batch(12, agents=(2, 5, 3, 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        traced = torch.jit.trace(
            Wrapper(),
            (example.x, example.hist_mask, example.batch, example.length, example.width),
            check_trace=False,
        )
    with torch.no_grad():
        got = traced(other.x, other.hist_mask, other.batch, other.length, other.width)
        want = model(other)
    for a, b in zip(got, want, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
