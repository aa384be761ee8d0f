"""Solvers: tableau order conditions, measured convergence order, tolerances, and step Jacobians."""

from __future__ import annotations

import math
from collections.abc import Callable
from fractions import Fraction

import pytest
import torch
from torch import Tensor

from mtpgo.models.solvers import SOLVERS, TABLEAUS, OdeintSolver, RungeKuttaSolver, Tableau, get_solver

torch.set_num_threads(1)
DTYPE = torch.float64
FIXED = [name for name in SOLVERS if get_solver(name).exportable]
ADAPTIVE = [name for name in SOLVERS if not get_solver(name).exportable]
TIGHT = {"rtol": 1e-10, "atol": 1e-12}


def _tight(name: str) -> dict[str, float]:
    return {} if name in TABLEAUS else TIGHT


def test_registry_names() -> None:
    assert len(set(SOLVERS)) == len(SOLVERS) and set(TABLEAUS) <= set(SOLVERS)
    assert set(FIXED) == set(TABLEAUS)
    for name in SOLVERS:
        solver = get_solver(name)
        assert solver.name == name
        assert isinstance(solver, RungeKuttaSolver if name in TABLEAUS else OdeintSolver)
        assert name in repr(solver)


def test_unknown_solver_lists_valid_names() -> None:
    with pytest.raises(ValueError, match="'rk45'") as info:
        get_solver("rk45")
    for name in SOLVERS:
        assert name in str(info.value)


def test_fixed_step_solver_rejects_options() -> None:
    with pytest.raises(ValueError, match="rtol"):
        get_solver("rk4", rtol=1e-3)


def test_default_tolerances_suit_float32() -> None:
    solver = get_solver("dopri5")
    assert isinstance(solver, OdeintSolver)
    assert (solver.rtol, solver.atol) == (1e-4, 1e-5)
    custom = get_solver("adams", rtol=1e-6, atol=1e-7, step_size=0.05)
    assert isinstance(custom, OdeintSolver)
    assert (custom.rtol, custom.atol, custom.options) == (1e-6, 1e-7, {"step_size": 0.05})


def test_bad_tableau_is_rejected() -> None:
    with pytest.raises(ValueError, match="row 1"):
        Tableau(a=((), (0.5, 0.5)), b=(0.5, 0.5), c=(0.0, 1.0), order=2)
    with pytest.raises(ValueError, match="sum to 1"):
        Tableau(a=((), (1.0,)), b=(0.5, 0.6), c=(0.0, 1.0), order=2)


# Butcher order conditions, one rooted tree each: (order, phi(b, A, c), 1 / gamma).
def _order_conditions(t: Tableau) -> list[tuple[int, Fraction, Fraction]]:
    s = t.stages

    def q(v: float) -> Fraction:
        return Fraction(v).limit_denominator(1000)

    b, c = [q(v) for v in t.b], [q(v) for v in t.c]
    a = [[q(t.a[i][j]) if j < i else Fraction(0) for j in range(s)] for i in range(s)]

    def av(v: list[Fraction]) -> list[Fraction]:
        return [sum((a[i][j] * v[j] for j in range(s)), Fraction(0)) for i in range(s)]

    def dot(u: list[Fraction], v: list[Fraction]) -> Fraction:
        return sum((x * y for x, y in zip(u, v, strict=True)), Fraction(0))

    c2, c3 = [x * x for x in c], [x**3 for x in c]
    return [
        (1, sum(b, Fraction(0)), Fraction(1)),
        (2, dot(b, c), Fraction(1, 2)),
        (3, dot(b, c2), Fraction(1, 3)),
        (3, dot(b, av(c)), Fraction(1, 6)),
        (4, dot(b, c3), Fraction(1, 4)),
        (4, dot([x * y for x, y in zip(b, c, strict=True)], av(c)), Fraction(1, 8)),
        (4, dot(b, av(c2)), Fraction(1, 12)),
        (4, dot(b, av(av(c))), Fraction(1, 24)),
    ]


@pytest.mark.parametrize("name", list(TABLEAUS))
def test_tableau_satisfies_order_conditions(name: str) -> None:
    tableau = TABLEAUS[name]
    conditions = _order_conditions(tableau)
    for order, value, expected in conditions:
        if order <= tableau.order:
            assert value == expected, f"{name}: order-{order} condition {value} != {expected}"
    higher = [value == expected for order, value, expected in conditions if order == tableau.order + 1]
    assert not higher or not all(higher), f"{name} is of higher order than declared"


def _riccati(x: Tensor) -> Tensor:
    return x * x  # dx/dt = x^2, x(t) = x0 / (1 - x0 t)


def _integrate(name: str, f: Callable[[Tensor], Tensor], x0: Tensor, t_end: float, steps: int) -> Tensor:
    solver, x = get_solver(name), x0
    for _ in range(steps):
        x = solver.step(f, x, t_end / steps)
    return x


@pytest.mark.parametrize("name", FIXED)
def test_fixed_step_solver_reaches_nominal_order(name: str) -> None:
    x0 = torch.tensor([[0.5], [0.25]], dtype=DTYPE)  # (2, 1): a batch of scalar problems
    exact = x0 / (1 - x0)
    errors = [(_integrate(name, _riccati, x0, 1.0, n) - exact).abs().max().item() for n in (20, 40)]
    observed = math.log2(errors[0] / errors[1])
    assert abs(observed - TABLEAUS[name].order) < 0.3, f"{name}: observed order {observed:.2f}"


@pytest.mark.parametrize("name", ADAPTIVE)
@pytest.mark.parametrize("tolerances", [{}, TIGHT], ids=["default", "tight"])
def test_adaptive_solver_meets_tolerance(name: str, tolerances: dict[str, float]) -> None:
    options: dict[str, float] = dict(tolerances)
    if name == "adams" and tolerances:
        options["step_size"] = 0.01  # several sub-steps, so the multistep formula is used
    solver = get_solver(name, **options)
    assert isinstance(solver, OdeintSolver)
    x0 = torch.tensor([0.1, 0.5, 2.0], dtype=DTYPE)
    x, steps = x0, 5
    for _ in range(steps):
        x = solver.step(lambda y: y * (1 - y), x, 0.2)  # logistic equation
    exact = 1 / (1 + (1 / x0 - 1) * math.exp(-1.0))
    allowed = 10 * steps * (solver.atol + solver.rtol * exact.abs())
    assert bool(((x - exact).abs() <= allowed).all()), (x - exact).abs()


def _pendulum(x: Tensor) -> Tensor:
    return torch.stack([x[..., 1], -torch.sin(x[..., 0]) - 0.3 * x[..., 1] ** 2], dim=-1)


def _pendulum_jacobian(x: Tensor) -> Tensor:
    zero, one = torch.zeros_like(x[..., 0]), torch.ones_like(x[..., 0])
    rows = [zero, one, -torch.cos(x[..., 0]), -0.6 * x[..., 1]]
    return torch.stack(rows, dim=-1).reshape(*x.shape[:-1], 2, 2)


@pytest.mark.parametrize("name", SOLVERS)
def test_step_with_jacobian_matches_autodiff_of_step(name: str) -> None:
    solver = get_solver(name, **_tight(name))
    x = torch.tensor([0.7, -1.2], dtype=DTYPE)
    x_next, jac = solver.step_with_jacobian(_pendulum, _pendulum_jacobian, x, 0.2)
    reference = torch.autograd.functional.jacobian(lambda s: solver.step(_pendulum, s, 0.2), x)
    torch.testing.assert_close(x_next, solver.step(_pendulum, x, 0.2), rtol=0, atol=1e-14)
    torch.testing.assert_close(jac, reference, rtol=1e-7, atol=1e-9)
    if name != "ef":  # the original's Euler Jacobian is not the Jacobian of these steps
        euler = torch.eye(2, dtype=DTYPE) + 0.2 * _pendulum_jacobian(x)
        assert (jac - euler).abs().max() > 1e-2


@pytest.mark.parametrize("name", SOLVERS)
def test_step_with_jacobian_batched_and_exact_flow(name: str) -> None:
    """Leading dims broadcast; on x' = x^2 F approaches the exact flow Jacobian 1 / (1 - x0 h)^2.

    dopri5 controls the error of the state only (F is the derivative of the steps it takes), so at the
    default rtol 1e-4 its F is accurate to a few 1e-3 here.
    """
    solver = get_solver(name)
    x = torch.tensor([[[0.5], [0.2]], [[-0.3], [1.0]], [[0.0], [0.8]]], dtype=DTYPE)  # (3, 2, 1)
    x_next, jac = solver.step_with_jacobian(_riccati, lambda s: (2 * s).unsqueeze(-1), x, 0.2)
    assert x_next.shape == (3, 2, 1) and jac.shape == (3, 2, 1, 1)
    order = TABLEAUS[name].order if name in TABLEAUS else 4
    flow = 1 / (1 - x * 0.2) ** 2
    allowed = 1e-2 if name == "dopri5" else 10 * 0.2 ** (order + 1)
    assert (jac[..., 0] - flow).abs().max() < allowed


@pytest.mark.parametrize("name", SOLVERS)
def test_constant_jacobian_stays_unbatched(name: str) -> None:
    """A state-independent (S, S) Jacobian gives an (S, S) F: exp(hA) for a nilpotent A."""
    a = torch.tensor([[0.0, 1.0], [0.0, 0.0]], dtype=DTYPE)
    x = torch.randn(4, 2, dtype=DTYPE)
    _, jac = get_solver(name).step_fused(lambda s: (s @ a.T, a), x, 0.2)
    expected = torch.eye(2, dtype=DTYPE) + 0.2 * a
    if name in TABLEAUS:
        assert jac.shape == (2, 2)
    torch.testing.assert_close(jac.expand(4, 2, 2), expected.expand(4, 2, 2), rtol=0, atol=1e-12)
