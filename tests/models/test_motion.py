"""Motion models: registry, equations, Jacobians (continuous and per solver step), clamping, gradients."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
import torch
from torch import Tensor

from mtpgo.models.ekf import process_noise, reference_jacobian
from mtpgo.models.motion import (
    BASELINE_MOTION_MODELS,
    LEARNED_MOTION_MODELS,
    MOTION_MODELS,
    MotionModel,
    NeuralODEModel,
    build_motion_model,
)
from mtpgo.models.solvers import SOLVERS, TABLEAUS, Solver, get_solver
from mtpgo.scene import DT, KINEMATICS

torch.set_num_threads(1)
DTYPE = torch.float64
# the neural ODEs' relative forms (ModelConfig.input_offset), beside every registry model
RELATIVE = [
    f"{name}-rel"
    for name, cls in MOTION_MODELS.items()
    if issubclass(cls, NeuralODEModel) and cls.relative_kinematics is not None
]
PAIRS = [(m, s) for m in [*MOTION_MODELS, *RELATIVE] for s in SOLVERS]
TIGHT = {"rtol": 1e-10, "atol": 1e-12}
# sampling ranges per state name: positions [m], velocities [m/s], accelerations [m/s^2], yaw [rad], speed
RANGES: dict[str, tuple[float, float]] = {
    "x": (-20, 20),
    "y": (-20, 20),
    "vx": (5, 30),
    "vy": (-3, 3),
    "ax": (-2, 2),
    "ay": (-2, 2),
}
RANGES |= {"psi": (-math.pi, math.pi), "v": (2, 25), "a": (-2, 2), "omega": (-0.5, 0.5)}


def make(name: str) -> MotionModel:
    """A registry model; suffix ``-rel``: its relative form (``input_offset``)."""
    torch.manual_seed(0)
    base, *flags = name.split("-")
    return build_motion_model(base, input_offset="rel" in flags).to(DTYPE)


def sample(model: MotionModel, lead: tuple[int, ...], seed: int = 0) -> tuple[Tensor, Tensor, Tensor]:
    """Random state (*lead, S), bounded input (*lead, 2) and static (lead[0], 1, P)-style parameters."""
    gen = torch.Generator().manual_seed(seed)
    lo = torch.tensor([RANGES[n][0] for n in model.state_names], dtype=DTYPE)
    hi = torch.tensor([RANGES[n][1] for n in model.state_names], dtype=DTYPE)
    state = lo + (hi - lo) * torch.rand(*lead, model.num_states, generator=gen, dtype=DTYPE)
    bounds = model.bounds.to(DTYPE)
    u = (2 * torch.rand(*lead, 2, generator=gen, dtype=DTYPE) - 1) * bounds
    length_shape = (*lead[:1], *([1] * (len(lead) - 1)))  # (N, 1, ...): one length per agent
    length = 3 + 3 * torch.rand(length_shape, generator=gen, dtype=DTYPE)
    kin = 20 * torch.rand(*length_shape, 7, generator=gen, dtype=DTYPE) - 10  # t0 kinematics
    return state, u, model.static_params(length, torch.full_like(length, 1.8), kin)


def solver_for(name: str) -> Solver:
    return get_solver(name, **({} if name in TABLEAUS else TIGHT))


def fd_jacobian(fn: Callable[[Tensor], Tensor], x: Tensor, eps: float = 1e-6) -> Tensor:
    """Central differences of ``fn`` (..., S) -> (..., S); every perturbation evaluated in one batch."""
    n = x.shape[-1]
    e = eps * torch.eye(n, dtype=x.dtype)
    plus, minus = fn(x.unsqueeze(-2) + e), fn(x.unsqueeze(-2) - e)  # (..., S_perturbed, S_out)
    return ((plus - minus) / (2 * eps)).transpose(-1, -2)


# --- registry -------------------------------------------------------------------------------------------
def test_registry_table_and_its_views() -> None:
    for name, cls in MOTION_MODELS.items():
        assert cls.name == name
        view = LEARNED_MOTION_MODELS if cls.learnable else BASELINE_MOTION_MODELS
        assert view[name] is cls
        assert name not in (BASELINE_MOTION_MODELS if cls.learnable else LEARNED_MOTION_MODELS)
    assert len(LEARNED_MOTION_MODELS) + len(BASELINE_MOTION_MODELS) == len(MOTION_MODELS)
    with pytest.raises(KeyError):
        LEARNED_MOTION_MODELS[next(iter(BASELINE_MOTION_MODELS))]


@pytest.mark.parametrize("name", MOTION_MODELS)
def test_has_velocity_is_what_the_kinematics_report(name: str) -> None:
    """The speed/yaw loss supervises exactly the models whose kinematics carry a velocity."""
    model = make(name)
    state, _, static = sample(model, (4,))
    speed = torch.linalg.vector_norm(model.kinematics(state, static)[..., 2:4], dim=-1)
    assert bool((speed > 0).all()) is model.has_velocity
    assert bool((speed == 0).all()) is not model.has_velocity


def test_unknown_model_lists_valid_names() -> None:
    with pytest.raises(ValueError, match="'bicycle'") as info:
        build_motion_model("bicycle")
    for name in MOTION_MODELS:
        assert name in str(info.value)


@pytest.mark.parametrize("bounds", [(1.0,), (-1.0, 2.0)])
def test_invalid_bounds_raise(bounds: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="bounds"):
        build_motion_model("2xi", bounds=bounds)  # type: ignore[arg-type]


@pytest.mark.parametrize("name", MOTION_MODELS)
def test_declared_facts(name: str) -> None:
    model = make(name)
    assert model.state_names[:2] == ("x", "y")
    assert len(model.input_names) == 2 and set(model.input_states) <= set(model.state_names)
    assert model.bounds.tolist() == pytest.approx(list(model.default_bounds))
    state, u, static = sample(model, (3, 2))
    assert static.shape == (3, 1, len(model.static_names))
    assert model.positions(state).shape == (3, 2, 2)
    assert name in repr(model)
    if not model.learnable:
        assert model.default_bounds == (0.0, 0.0)
        torch.testing.assert_close(model.derivative(state, u, static), model.derivative(state, 0 * u, static))


# --- equations ------------------------------------------------------------------------------------------
def _np_mlp(model: MotionModel, field: str, z: list[float]) -> float:
    """The model's MLP ``field`` (f1 or f2) evaluated independently in numpy (ELU hidden layers)."""
    mlp = getattr(model, field)
    h = np.asarray(z)
    for layer in mlp.hidden:
        a = layer.weight.detach().numpy() @ h + layer.bias.detach().numpy()
        h = np.where(a > 0, a, np.expm1(a))
    return float((mlp.out.weight.detach().numpy() @ h + mlp.out.bias.detach().numpy())[0])


def _beta(lf: float, lr: float, steer: float) -> float:
    return math.atan(lr / (lf + lr) * math.tan(steer))


# name -> (state, u, static, expected derivative as a function of the model: NODE weights are random)
CASES: dict[str, tuple[list[float], list[float], list[float], Callable[[MotionModel], list[float]]]] = {
    "1xi": ([1.0, 2.0], [3.0, -4.0], [], lambda _m: [3.0, -4.0]),
    "2xi": ([1.0, 2.0, 3.0, 4.0], [0.5, -0.7], [], lambda _m: [3.0, 4.0, 0.5, -0.7]),
    "3xi": ([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], [0.5, -0.7], [], lambda _m: [3.0, 4.0, 5.0, 6.0, 0.5, -0.7]),
    "cl": (
        [1.0, 2.0, 0.3, 10.0],
        [2.0, -1.0],
        [],
        lambda _m: [10 * math.cos(0.3), 10 * math.sin(0.3), 20 / 101, -1],
    ),
    "ct": (
        [1.0, 2.0, 0.3, 10.0],
        [0.05, -1.0],
        [],
        lambda _m: [10 * math.cos(0.3), 10 * math.sin(0.3), 0.5, -1],
    ),
    "uc": (
        [1.0, 2.0, -2.0, 4.0],
        [0.4, 2.0],
        [],
        lambda _m: [4 * math.cos(-2.0), 4 * math.sin(-2.0), 0.4, 2.0],
    ),
    "st": (
        [1.0, 2.0, 0.3, 10.0],
        [0.1, 1.0],
        [1.2, 1.5],
        lambda _m: [
            10 * math.cos(0.3 + _beta(1.2, 1.5, 0.1)),
            10 * math.sin(0.3 + _beta(1.2, 1.5, 0.1)),
            10 / 1.5 * math.sin(_beta(1.2, 1.5, 0.1)),
            1.0,
        ],
    ),
    "node1": (
        [1.0, -2.0],
        [0.3, -0.6],
        [],
        # the fields read positions in units of 50 m (FirstOrderNODE.field_scale) and output 10 m/s units
        lambda m: [
            10.0 * _np_mlp(m, "f1", [1.0 / 50, -2.0 / 50, 0.3]),
            10.0 * _np_mlp(m, "f2", [1 / 50, -2 / 50, -0.6]),
        ],
    ),
    "node2": (
        [1.0, 2.0, 3.0, -1.0],
        [0.3, -0.6],
        [],
        lambda m: [3.0, -1.0, _np_mlp(m, "f1", [3.0, -1.0, 0.3]), _np_mlp(m, "f2", [3.0, -1.0, -0.6])],
    ),
    "cv": ([1.0, 2.0, 3.0, 4.0], [0.5, -0.7], [], lambda _m: [3.0, 4.0, 0.0, 0.0]),
    "ca": ([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], [0.5, -0.7], [], lambda _m: [3.0, 4.0, 5.0, 6.0, 0.0, 0.0]),
    # x, y, psi, v, omega: inputs ignored
    "ctrv": (
        [1.0, 2.0, 0.3, 10.0, 0.2],
        [0.5, -0.7],
        [],
        lambda _m: [10 * math.cos(0.3), 10 * math.sin(0.3), 0.2, 0.0, 0.0],
    ),
    # x, y, psi, v, a, omega
    "ctra": (
        [1.0, 2.0, 0.3, 10.0, -1.5, 0.2],
        [0.5, -0.7],
        [],
        lambda _m: [10 * math.cos(0.3), 10 * math.sin(0.3), 0.2, -1.5, 0.0, 0.0],
    ),
}


def test_every_model_has_a_hand_case() -> None:
    assert set(CASES) == set(MOTION_MODELS)


@pytest.mark.parametrize("name", MOTION_MODELS)
def test_derivative_matches_equations(name: str) -> None:
    model = make(name)
    state, u, static, expected = CASES[name]
    t = [torch.tensor(v, dtype=DTYPE) for v in (state, u, static)]
    got = model.derivative(*t)
    torch.testing.assert_close(got, torch.tensor(expected(model), dtype=DTYPE), rtol=1e-12, atol=1e-12)
    # leading dims broadcast: (2, 3, S) states, (2, 3, 2) inputs, (2, 1, P) static
    batched = model.derivative(t[0].expand(2, 3, -1), t[1].expand(2, 3, -1), t[2].expand(2, 1, -1))
    torch.testing.assert_close(batched, got.expand(2, 3, -1))


def test_curvilinear_turn_rate_approaches_u1_over_v() -> None:
    model = make("cl")
    for v in (5.0, 10.0, 30.0):
        state = torch.tensor([0.0, 0.0, 0.0, v], dtype=DTYPE)
        rate = model.derivative(state, torch.tensor([4.0, 0.0], dtype=DTYPE), torch.zeros(0, dtype=DTYPE))[2]
        assert abs(rate.item() - 4.0 / v) <= 4.0 / v / v**2  # relative error <= eps^2 / v^2, eps = 1 m/s
    stopped = torch.tensor([0.0, 0.0, 0.0, 0.0], dtype=DTYPE)
    assert (
        model.derivative(stopped, torch.tensor([10.0, 0.0], dtype=DTYPE), torch.zeros(0, dtype=DTYPE))[2] == 0
    )


def test_single_track_axle_distances_from_length() -> None:
    model = make("st")
    lengths = torch.tensor([4.5, 12.0, 0.0], dtype=DTYPE)
    expected = torch.tensor([[1.35, 1.35], [3.6, 3.6], [0.3, 0.3]], dtype=DTYPE)
    torch.testing.assert_close(model.static_params(lengths, torch.ones(3, dtype=DTYPE)), expected)


# --- Jacobians ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", [*MOTION_MODELS, *RELATIVE])
def test_state_jacobian_matches_finite_differences_and_autodiff(name: str) -> None:
    model = make(name)
    state, u, static = sample(model, (3, 2))
    jac = model.state_jacobian(state, u, static)
    assert jac.shape == (3, 2, model.num_states, model.num_states)
    fd = fd_jacobian(lambda s: model.derivative(s, u.unsqueeze(-2), static.unsqueeze(-2)), state)
    torch.testing.assert_close(jac, fd, rtol=1e-6, atol=1e-7)
    auto = torch.func.vmap(torch.func.jacrev(model.derivative))(
        state.flatten(0, 1), u.flatten(0, 1), static.expand(3, 2, -1).flatten(0, 1)
    )
    torch.testing.assert_close(jac.flatten(0, 1), auto, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(("name", "solver_name"), PAIRS)
def test_step_jacobian_matches_finite_differences_and_autodiff(name: str, solver_name: str) -> None:
    model, solver = make(name), solver_for(solver_name)
    lead = (2, 2) if solver.exportable else (1, 2)
    state, u, static = sample(model, lead, seed=1)
    x_next, jac = model.step(state, u, static, solver, DT)
    assert x_next.shape == state.shape and jac.shape == (*state.shape, model.num_states)
    u_, p_ = u.unsqueeze(-2), static.unsqueeze(-2)  # broadcast over the perturbations
    fd = fd_jacobian(lambda s: solver.step(lambda x: model.derivative(x, u_, p_), s, DT), state)
    torch.testing.assert_close(jac, fd, rtol=1e-6, atol=1e-6)
    auto = reference_jacobian(
        lambda s, u_, p: solver.step(lambda x: model.derivative(x, u_, p), s, DT),
        state,
        u,
        static,
        solver.exportable,
    )
    tol = 1e-12 if solver.exportable else 1e-7
    torch.testing.assert_close(jac, auto, rtol=tol, atol=tol)
    torch.testing.assert_close(x_next, solver.step(lambda x: model.derivative(x, u, static), state, DT))


def test_step_jacobian_is_not_the_euler_jacobian() -> None:
    """The original took I + h J_f whatever the solver; for ST with RK4 that is far off the step's F."""
    model = make("st")
    state, u, static = sample(model, (4, 2), seed=2)
    _, jac = model.step(state, u, static, get_solver("rk4"), DT)
    euler = torch.eye(4, dtype=DTYPE) + DT * model.state_jacobian(state, u, static)
    assert (jac - euler).abs().max() > 0.1


# --- inputs, noise, state conversions --------------------------------------------------------------------
@pytest.mark.parametrize("name", MOTION_MODELS)
@pytest.mark.parametrize("bounds", [None, (1.5, 0.25)])
def test_clamp_holds_at_the_bounds(name: str, bounds: tuple[float, float] | None) -> None:
    model = build_motion_model(name, bounds=bounds).to(DTYPE)
    b = model.bounds.clone()
    assert b.tolist() == pytest.approx(list(model.default_bounds if bounds is None else bounds))
    u = torch.stack([-3 * b - 1, -b, -0.5 * b, 0 * b, 0.5 * b, b, 3 * b + 1]).requires_grad_(True)  # (7, 2)
    out = model.clamp(u)
    expected = torch.stack([-b, -b, -0.5 * b, 0 * b, 0.5 * b, b, b])
    torch.testing.assert_close(out, expected, rtol=0, atol=0)
    out.sum().backward()
    assert u.grad is not None
    assert (u.grad[[0, 6]] == 0).all()  # saturated
    inside = u.grad[[2, 4]][(b > 0).expand(2, 2)]
    assert (inside == 1).all()


@pytest.mark.parametrize("name", MOTION_MODELS)
def test_noise_enters_where_each_input_enters(name: str) -> None:
    model = make(name)
    gain = model.noise_gain(DT)
    assert gain.shape == (model.num_states, 2)
    state, u, static = sample(model, (), seed=3)
    du = torch.func.jacrev(model.derivative, argnums=1)(state, u, static)  # (S, 2)
    for col, target in enumerate(model.input_states):
        row = model.state_names.index(target)
        expected = torch.zeros(model.num_states, dtype=DTYPE)
        expected[row] = DT
        torch.testing.assert_close(gain[:, col], expected)
        if model.learnable:
            assert du[row, col].abs() > 1e-6, f"{name}: u{col + 1} does not drive {target}"
            assert du[row, 1 - col] == 0, f"{name}: u{2 - col} also drives {target}"


@pytest.mark.parametrize("name", MOTION_MODELS)
def test_initial_state_and_kinematics_round_trip(name: str) -> None:
    model = make(name)
    gen = torch.Generator().manual_seed(4)
    kin = torch.randn(5, len(KINEMATICS), generator=gen, dtype=DTYPE) * 3
    kin[:, 2] += 10  # moving along +x
    kin[:, 6] = torch.atan2(kin[:, 3], kin[:, 2])  # heading = direction of travel
    static = model.static_params(torch.full((5,), 4.5, dtype=DTYPE), torch.full((5,), 1.8, dtype=DTYPE))
    state = model.initial_state(kin, static)
    assert state.shape == (5, model.num_states)
    back = model.kinematics(state, static)
    assert back.shape == (5, len(KINEMATICS))
    names = set(model.state_names)
    kept = {"x", "y"} | ({"vx", "vy", "psi"} if names & {"vx", "v"} else set()) | (names & {"ax", "ay"})
    for i, kname in enumerate(KINEMATICS):
        if kname in kept:
            torch.testing.assert_close(back[:, i], kin[:, i], msg=f"{name}: {kname}")
        elif "omega" in names and kname in ("ax", "ay"):
            continue  # CTRV/CTRA reconstruct them from the turn rate: test_turn_rate_models_*
        else:
            assert (back[:, i] == 0).all(), f"{name}: {kname} has no state and should be 0"


def test_turn_rate_models_initial_state_from_the_t0_acceleration() -> None:
    # v = 10 m/s along psi = 0.3; 1 m/s^2 along the heading, 2 m/s^2 to its left
    psi, c, s_ = 0.3, math.cos(0.3), math.sin(0.3)
    a_lon, a_lat = 1.0, 2.0
    kin = torch.tensor(
        [[1.0, 2.0, 10 * c, 10 * s_, a_lon * c - a_lat * s_, a_lon * s_ + a_lat * c, psi]], dtype=DTYPE
    )
    omega = a_lat * 10 / (100 + 1)  # a_lat / v, softened by the 1 m/s speed floor
    none = torch.zeros(1, 0, dtype=DTYPE)
    ctra, ctrv = make("ctra"), make("ctrv")
    expected = torch.tensor([[1.0, 2.0, psi, 10.0, a_lon, omega]], dtype=DTYPE)
    torch.testing.assert_close(ctra.initial_state(kin, none), expected)
    torch.testing.assert_close(ctrv.initial_state(kin, none), expected[:, [0, 1, 2, 3, 5]])
    back = ctra.kinematics(expected, none)[0]
    lat = 10 * omega
    torch.testing.assert_close(
        back[4:6], torch.tensor([a_lon * c - lat * s_, a_lon * s_ + lat * c], dtype=DTYPE)
    )


@pytest.mark.parametrize("name", ["ctrv", "ctra"])
def test_turn_rate_models_drive_a_circle(name: str) -> None:
    """With zero acceleration both follow the circle of radius v / omega; RK4 over 5 s stays on it."""
    model, solver = make(name), get_solver("rk4")
    state = torch.tensor([0.0, 0.0, 0.0, 10.0, *([0.0] if name == "ctra" else []), 0.2], dtype=DTYPE)
    none, u = torch.zeros(0, dtype=DTYPE), torch.zeros(2, dtype=DTYPE)
    for _ in range(25):
        state, _ = model.step(state, u, none, solver, DT)
    t, r = 25 * DT, 10.0 / 0.2
    expected = torch.tensor([r * math.sin(0.2 * t), r * (1 - math.cos(0.2 * t))], dtype=DTYPE)
    torch.testing.assert_close(state[:2], expected, rtol=0, atol=1e-6)
    assert state[2].item() == pytest.approx(0.2 * t)


@pytest.mark.parametrize("name", MOTION_MODELS)
def test_conversions_are_nan_free_at_standstill(name: str) -> None:
    model = make(name)
    kin = torch.zeros(2, len(KINEMATICS), dtype=DTYPE, requires_grad=True)
    static = model.static_params(torch.zeros(2, dtype=DTYPE), torch.zeros(2, dtype=DTYPE))
    state = model.initial_state(kin, static)
    out = model.kinematics(state, static)
    (out.sum() + model.derivative(state, torch.ones(2, 2, dtype=DTYPE), static).sum()).backward()
    assert kin.grad is not None
    assert torch.isfinite(out).all() and torch.isfinite(kin.grad).all()


# --- gradients -----------------------------------------------------------------------------------------
@pytest.mark.parametrize(("name", "solver_name"), PAIRS)
def test_gradients_flow_through_propagate(name: str, solver_name: str) -> None:
    model, solver = make(name), get_solver(solver_name)
    state, u, static = sample(model, (1, 2), seed=5)
    u = u.clone().requires_grad_(True)
    q = (0.1 * torch.eye(2, dtype=DTYPE)).expand(1, 2, 2, 2).clone().requires_grad_(True)
    cov = 1e-5 * torch.eye(model.num_states, dtype=DTYPE).expand(1, 2, -1, -1)
    x, p = state, cov
    for _ in range(2):
        x, p = model.propagate(x, p, u, q, static, solver, DT)
    (x.sum() + p.diagonal(dim1=-2, dim2=-1).sum() + p.sum()).backward()
    assert q.grad is not None and q.grad.abs().sum() > 0
    if model.learnable:
        assert u.grad is not None and torch.isfinite(u.grad).all() and u.grad.abs().sum() > 0
    else:  # the baselines ignore their inputs
        assert u.grad is None or (u.grad == 0).all()
    if isinstance(model, NeuralODEModel):
        for pname, param in model.named_parameters():
            assert param.grad is not None and param.grad.abs().sum() > 0, pname


ENTRY_PAIRS = [(m, s) for m in [*MOTION_MODELS, *RELATIVE] if make(m).has_entries for s in TABLEAUS]


@pytest.mark.parametrize(("name", "solver_name"), ENTRY_PAIRS)
def test_entries_path_equals_the_tensor_path(name: str, solver_name: str) -> None:
    """The layout of compiled steps (mtpgo.models.entries) computes the tensor path's update and gradients."""
    model, solver = make(name), get_solver(solver_name)
    state, u, static = sample(model, (3, 2), seed=9)
    state, u = state.requires_grad_(True), u.requires_grad_(True)
    gen = torch.Generator().manual_seed(10)
    r = torch.randn(3, 2, model.num_states, model.num_states, generator=gen, dtype=DTYPE)
    cov = (r @ r.transpose(-1, -2)).requires_grad_(True)
    sigma = (0.1 + torch.rand(3, 2, 2, generator=gen, dtype=DTYPE)).requires_grad_(True)
    rho = (0.8 * torch.rand(3, 2, generator=gen, dtype=DTYPE) - 0.4).requires_grad_(True)
    q = process_noise(sigma, rho)
    dense = model._propagate_closed(state, cov, u, q, static, solver=solver, dt=DT)
    entries = model._propagate_entries(state, cov, u, q, static, solver.tableau, DT)
    w = [torch.randn(t.shape, generator=gen, dtype=DTYPE) for t in dense]
    inputs = (state, u, sigma, rho)
    grads = []
    for x, p in (dense, entries):
        torch.testing.assert_close(p, p.transpose(-1, -2), rtol=0, atol=0)
        loss = (x * w[0]).sum() + (p * w[1]).sum()
        grads.append(torch.autograd.grad(loss, inputs, retain_graph=True, materialize_grads=True))
    for a, b in zip(dense, entries, strict=True):
        torch.testing.assert_close(b, a, **TIGHT)
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(b, a, **TIGHT)


@pytest.mark.parametrize("name", LEARNED_MOTION_MODELS)
def test_leading_dims_are_free(name: str) -> None:
    model, solver = make(name), get_solver("heun")
    state, u, static = sample(model, (2, 3, 2), seed=6)
    static = static.expand(2, 3, 1, -1)
    cov = 1e-5 * torch.eye(model.num_states, dtype=DTYPE).expand(2, 3, 2, -1, -1)
    q = 0.2 * torch.eye(2, dtype=DTYPE).expand(2, 3, 2, 2, 2)
    x, p = model.propagate(state, cov, u, q, static, solver, DT)
    assert x.shape == state.shape and p.shape == cov.shape
    flat = model.propagate(
        state.flatten(0, 1),
        cov.flatten(0, 1),
        u.flatten(0, 1),
        q.flatten(0, 1),
        static.flatten(0, 1),
        solver,
        DT,
    )
    torch.testing.assert_close(x.flatten(0, 1), flat[0])
    torch.testing.assert_close(p.flatten(0, 1), flat[1])
    single = model.propagate(
        state[1, 2, 1], cov[1, 2, 1], u[1, 2, 1], q[1, 2, 1], static[1, 2, 0], solver, DT
    )
    torch.testing.assert_close(single[0], x[1, 2, 1])
    torch.testing.assert_close(single[1], p[1, 2, 1])


def test_a_model_without_a_jacobian_is_refused() -> None:
    class NoJacobian(MotionModel):
        name = "nojac"
        state_names = ("x", "y")
        input_names = ("u1", "u2")
        input_states = ("x", "y")
        default_bounds = (1.0, 1.0)

    with pytest.raises(TypeError, match="state_jacobian"):
        NoJacobian()


@pytest.mark.parametrize("name", [n for n, cls in MOTION_MODELS.items() if cls.linear])
def test_linear_models_have_a_constant_transition(name: str) -> None:
    model, solver = make(name), get_solver("rk4")
    s1, u1, p1 = sample(model, (2, 3), seed=7)
    s2, u2, p2 = sample(model, (2, 3), seed=8)
    f1, f2 = model.step(s1, u1, p1, solver, DT)[1], model.step(s2, u2, p2, solver, DT)[1]
    torch.testing.assert_close(f1, f2, rtol=0, atol=0)
    torch.testing.assert_close(f1[0, 0], torch.linalg.matrix_exp(DT * model.state_jacobian(s1, u1, p1)[0, 0]))


def test_neural_ode_output_scale_multiplies_the_fields_and_old_checkpoints_read_as_one() -> None:
    from mtpgo.models.build import with_legacy_defaults
    from mtpgo.models.config import ModelConfig

    a, b = make("node1"), build_motion_model("node1", None, output_scale=1.0).to(DTYPE)
    b.load_state_dict(a.state_dict())
    state, u = torch.tensor([3.0, -4.0], dtype=DTYPE), torch.tensor([0.2, 0.1], dtype=DTYPE)
    fa, ja = a.derivative_and_jacobian(state, u, torch.zeros(0, dtype=DTYPE))
    fb, jb = b.derivative_and_jacobian(state, u, torch.zeros(0, dtype=DTYPE))
    torch.testing.assert_close(fa, 10.0 * fb)
    torch.testing.assert_close(ja, 10.0 * jb)
    old = ModelConfig(motion="node1").to_dict()
    del old["node_output_scale"]
    assert ModelConfig.from_dict(with_legacy_defaults(old)).node_output_scale == 1.0
    assert (
        ModelConfig.from_dict(with_legacy_defaults(ModelConfig(motion="node1").to_dict())).node_output_scale
        is None
    )
    with pytest.raises(ValueError, match="node_output_scale"):
        ModelConfig(motion="node1", node_output_scale=0.0)


def test_relative_node1_adds_the_t0_velocity_to_its_fields() -> None:
    plain, rel = make("node1"), make("node1-rel")
    rel.load_state_dict(plain.state_dict())
    kin = torch.tensor([[1.0, 2.0, 31.0, -0.5, 0.3, 0.0, 0.1]], dtype=DTYPE)
    static = rel.static_params(torch.tensor([4.5], dtype=DTYPE), torch.tensor([1.8], dtype=DTYPE), kin)
    torch.testing.assert_close(static, kin[:, 2:4])
    state, u = torch.tensor([[3.0, -4.0]], dtype=DTYPE), torch.tensor([[0.2, 0.1]], dtype=DTYPE)
    f_rel, j_rel = rel.derivative_and_jacobian(state, u, static)
    f, j = plain.derivative_and_jacobian(state, u, torch.zeros(1, 0, dtype=DTYPE))
    torch.testing.assert_close(f_rel, f + kin[:, 2:4])
    torch.testing.assert_close(j_rel, j)  # a constant offset
    with pytest.raises(ValueError, match="needs the t0 kinematics"):
        rel.static_params(torch.ones(1), torch.ones(1))
    assert build_motion_model("node2", input_offset=True).relative  # type: ignore[attr-defined]
    assert not build_motion_model("node2").relative  # type: ignore[attr-defined]


def test_removed_node_origin_reads_frame_and_rejects_start() -> None:
    from mtpgo.models.build import with_legacy_defaults
    from mtpgo.models.config import ModelConfig

    stored = {**ModelConfig(motion="node1").to_dict(), "node_origin": "frame"}  # written while it existed
    assert "node_origin" not in ModelConfig.from_dict(stored).to_dict()
    assert ModelConfig.from_dict(with_legacy_defaults(stored)) == ModelConfig(motion="node1")
    with pytest.raises(ValueError, match=r"node_origin 'start' is no longer supported"):
        ModelConfig.from_dict({**stored, "node_origin": "start"})
    with pytest.raises(TypeError, match="node_origin"):
        ModelConfig(motion="node1", node_origin="frame")  # type: ignore[call-arg]
