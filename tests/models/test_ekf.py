"""EKF time update: the formulas, covariance health over a horizon, closed vs autodiff, ONNX export."""

from __future__ import annotations

import io
import math
import warnings

import numpy as np
import onnxruntime as ort
import pytest
import torch
from torch import Tensor, nn

from mtpgo.models.ekf import process_noise, process_noise_term, reference_jacobian, time_update
from mtpgo.models.motion import JACOBIANS, MOTION_MODELS, MotionModel, build_motion_model
from mtpgo.models.solvers import SOLVERS, Solver, get_solver
from mtpgo.scene import DT, HORIZON_STEPS

torch.set_num_threads(1)
DTYPE = torch.float64
PAIRS = [(m, s) for m in MOTION_MODELS for s in SOLVERS]
EXPORTABLE = [name for name in SOLVERS if get_solver(name).exportable]


def make(name: str, dtype: torch.dtype = DTYPE) -> MotionModel:
    torch.manual_seed(0)
    return build_motion_model(name).to(dtype)


def start(
    model: MotionModel, n: int, m: int, gen: torch.Generator, dtype: torch.dtype = DTYPE
) -> tuple[Tensor, ...]:
    """A plausible initial state (n, m, S) from kinematics, static (n, 1, P) and P0 = 1e-5 I."""
    kin = torch.zeros(n, 1, 7, dtype=dtype)
    kin[..., :2] = 10 * torch.randn(n, 1, 2, generator=gen, dtype=dtype)
    kin[..., 2] = 5 + 20 * torch.rand(n, 1, generator=gen, dtype=dtype)
    kin[..., 3:6] = torch.randn(n, 1, 3, generator=gen, dtype=dtype)
    kin[..., 6] = torch.atan2(kin[..., 3], kin[..., 2])
    length = 3 + 3 * torch.rand(n, 1, generator=gen, dtype=dtype)
    static = model.static_params(length, torch.full_like(length, 1.8))
    state = model.initial_state(kin, static).expand(n, m, -1)
    cov = 1e-5 * torch.eye(model.num_states, dtype=dtype).expand(n, m, -1, -1)
    return state, cov, static


def random_inputs(model: MotionModel, n: int, m: int, gen: torch.Generator) -> tuple[Tensor, Tensor]:
    """Clamped inputs (n, m, 2), half of them saturated, and random noise covariances (n, m, 2, 2)."""
    u = model.clamp(2 * model.bounds.to(DTYPE) * torch.randn(n, m, 2, generator=gen, dtype=DTYPE))
    sigma = 0.05 + 2 * torch.rand(n, m, 2, generator=gen, dtype=DTYPE)
    rho = 1.8 * torch.rand(n, m, generator=gen, dtype=DTYPE) - 0.9
    return u, process_noise(sigma, rho)


def test_process_noise_matrix() -> None:
    sigma = torch.tensor([[0.5, 2.0], [1.0, 1.0]], dtype=DTYPE)
    rho = torch.tensor([0.3, -0.99], dtype=DTYPE)
    q = process_noise(sigma, rho)
    expected = torch.tensor([[[0.25, 0.3], [0.3, 4.0]], [[1.0, -0.99], [-0.99, 1.0]]], dtype=DTYPE)
    torch.testing.assert_close(q, expected)
    assert bool((torch.linalg.eigvalsh(q) > 0).all())


def test_noise_term_and_time_update_formulas() -> None:
    gen = torch.Generator().manual_seed(1)
    gain = DT * torch.tensor([[0, 0], [0, 0], [1, 0], [0, 1]], dtype=DTYPE)
    q = process_noise(torch.tensor([0.7, 1.3], dtype=DTYPE), torch.tensor(0.4, dtype=DTYPE))
    noise = process_noise_term(gain, q)
    expected_noise = torch.zeros(4, 4, dtype=DTYPE)
    expected_noise[2:, 2:] = DT**2 * q
    torch.testing.assert_close(noise, expected_noise)
    a = torch.randn(3, 4, 4, generator=gen, dtype=DTYPE)
    cov = a @ a.transpose(-1, -2) + torch.eye(4, dtype=DTYPE)
    f = torch.randn(3, 4, 4, generator=gen, dtype=DTYPE)
    out = time_update(cov, f, noise)
    torch.testing.assert_close(out, f @ cov @ f.transpose(-1, -2) + noise)
    assert torch.equal(out, out.transpose(-1, -2))
    # a constant (S, S) transition broadcasts over the batch
    torch.testing.assert_close(time_update(cov, f[0], noise), time_update(cov, f[0].expand(3, 4, 4), noise))


@pytest.mark.parametrize("batched", [True, False])
def test_reference_jacobian_of_a_known_map(batched: bool) -> None:
    a = torch.tensor([[1.0, 2.0], [0.5, -1.0]], dtype=DTYPE)

    def one_step(s: Tensor, u: Tensor, _p: Tensor) -> Tensor:
        return s @ a.T + torch.sin(s) * u

    s = torch.randn(3, 2, 2, dtype=DTYPE)
    u = torch.randn(3, 2, 2, dtype=DTYPE)
    jac = reference_jacobian(one_step, s, u, torch.zeros(3, 1, 0, dtype=DTYPE), batched=batched)
    torch.testing.assert_close(jac, a + torch.diag_embed(torch.cos(s) * u))


def test_unknown_jacobian_mode_lists_valid_ones() -> None:
    model = make("2xi")
    state, cov, static = start(model, 1, 1, torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match="'jacrev'") as info:
        model.propagate(
            state,
            cov,
            torch.zeros(1, 1, 2, dtype=DTYPE),
            cov[..., :2, :2],
            static,
            get_solver("ef"),
            DT,
            "jacrev",
        )
    assert all(mode in str(info.value) for mode in JACOBIANS)


def _rollout(
    model: MotionModel, solver: Solver, jacobian: str, seed: int, n: int = 2, m: int = 3
) -> list[Tensor]:
    gen = torch.Generator().manual_seed(seed)
    state, cov, static = start(model, n, m, gen)
    covs = []
    for _ in range(HORIZON_STEPS):
        u, q = random_inputs(model, n, m, gen)
        state, cov = model.propagate(state, cov, u, q, static, solver, DT, jacobian=jacobian)
        covs.append(cov)
    return covs


@pytest.mark.parametrize(("name", "solver_name"), PAIRS)
def test_covariance_stays_symmetric_positive_definite(name: str, solver_name: str) -> None:
    model = make(name)
    covs = _rollout(model, get_solver(solver_name), "closed", seed=2)
    for k, cov in enumerate(covs):
        assert torch.equal(cov, cov.transpose(-1, -2)), f"step {k}: not symmetric"
        eig = torch.linalg.eigvalsh(cov)
        assert bool((eig > 0).all()), f"step {k}: smallest eigenvalue {eig.min().item():.3g}"
        assert bool((torch.linalg.cholesky_ex(cov).info == 0).all())
    # the noise accumulates: the position variance grows over the horizon
    assert bool((covs[-1][..., 0, 0] > covs[0][..., 0, 0]).all())


@pytest.mark.parametrize(("name", "solver_name"), PAIRS)
def test_closed_form_matches_autodiff_reference(name: str, solver_name: str) -> None:
    model, solver = make(name), get_solver(solver_name)
    steps = 3 if solver.exportable else 2
    gen = torch.Generator().manual_seed(3)
    state, cov, static = start(model, 2, 2, gen)
    ref_state, ref_cov = state, cov
    for _ in range(steps):
        u, q = random_inputs(model, 2, 2, gen)
        state, cov = model.propagate(state, cov, u, q, static, solver, DT)
        ref_state, ref_cov = model.propagate(ref_state, ref_cov, u, q, static, solver, DT, "autodiff")
    # adaptive steps: autodiff also differentiates the step-size choice (differences of order rtol)
    tol = 1e-10 if solver.exportable else 2e-3
    torch.testing.assert_close(state, ref_state, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(cov, ref_cov, rtol=tol, atol=tol * float(ref_cov.detach().abs().max()))


class _Propagate(nn.Module):
    def __init__(self, model: MotionModel, solver: Solver) -> None:
        super().__init__()
        self.model, self.solver = model, solver

    def forward(
        self, state: Tensor, cov: Tensor, u: Tensor, q: Tensor, static: Tensor
    ) -> tuple[Tensor, Tensor]:
        return self.model.propagate(state, cov, self.model.clamp(u), q, static, self.solver, DT)


def _onnx_roundtrip(name: str, solver_name: str) -> None:
    model = make(name, torch.float32)
    wrapper = _Propagate(model, get_solver(solver_name))
    gen = torch.Generator().manual_seed(4)

    def inputs(n: int) -> tuple[Tensor, ...]:
        state, cov, static = start(model, n, 2, gen, torch.float32)
        u = 2 * model.bounds * torch.randn(n, 2, 2, generator=gen)
        q = process_noise(0.1 + torch.rand(n, 2, 2, generator=gen), torch.zeros(n, 2)).float()
        return state.contiguous(), cov.contiguous(), u, q, static

    names = ["state", "cov", "u", "q", "static"]
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            wrapper,
            inputs(3),
            buffer,  # type: ignore[arg-type]  # a file object works, the stub says path
            dynamo=False,
            opset_version=18,
            input_names=names,
            output_names=["next_state", "next_cov"],
            dynamic_axes={k: {0: "agents"} for k in names},
        )
    session = ort.InferenceSession(buffer.getvalue(), providers=["CPUExecutionProvider"])
    test = inputs(5)  # another batch size: the exported graph is not specialised to the traced one
    feeds = dict(zip(names, (t.numpy() for t in test), strict=True))
    got = session.run(None, {i.name: feeds[i.name] for i in session.get_inputs()})
    expected = wrapper(*test)
    for g, e in zip(got, expected, strict=True):
        scale = float(e.detach().abs().max())
        np.testing.assert_allclose(g, e.detach().numpy(), rtol=1e-5, atol=1e-6 * max(scale, 1.0))


@pytest.mark.parametrize("name", MOTION_MODELS)
def test_closed_form_propagate_exports_to_onnx(name: str) -> None:
    _onnx_roundtrip(name, "rk4")


@pytest.mark.parametrize("solver_name", [s for s in EXPORTABLE if s != "rk4"])
def test_every_explicit_solver_exports_to_onnx(solver_name: str) -> None:
    _onnx_roundtrip("st", solver_name)


@pytest.mark.parametrize("name", MOTION_MODELS)
def test_float32_position_covariance_stays_positive_definite(name: str) -> None:
    """In float32 (the training dtype) the 2x2 position block stays positive definite over the horizon."""
    model = make(name, torch.float32)
    gen = torch.Generator().manual_seed(5)
    state, cov, static = start(model, 2, 3, gen, torch.float32)
    for _ in range(HORIZON_STEPS):
        u, q = random_inputs(model, 2, 3, gen)
        state, cov = model.propagate(state, cov, u.float(), q.float(), static, get_solver("rk4"), DT)
        assert bool((torch.linalg.eigvalsh(cov[..., :2, :2]) > 0).all())
    assert math.isfinite(float(cov.detach().abs().max()))
