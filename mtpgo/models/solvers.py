r"""One-step ODE solvers for the motion models, with the Jacobian of the step they take.

The motion models are autonomous over one step: the input ``u`` is held constant for the step, and the
caller closes over it, so a solver only ever sees ``f(x)``. Every solver advances ``x`` by one step ``h``
(``mtpgo.scene.DT`` = 0.2 s in this project) and can also return

.. math::
    F = \frac{\partial x_{k+1}}{\partial x_k},

the state-transition matrix of the extended Kalman filter's time update.

Which step each Jacobian differentiates:

- **Explicit Runge-Kutta** (the keys of ``TABLEAUS``, one Butcher tableau each, one generic step).
  :math:`F` is the exact Jacobian of the discrete step actually taken, obtained by pushing the closed-form
  model Jacobian :math:`J_f` through the stages:

  .. math::
      k_i = f\Big(x + h \sum_j a_{ij} k_j\Big), \quad
      \frac{\partial k_i}{\partial x} = J_f(\text{stage}_i)
          \Big(I + h \sum_j a_{ij} \frac{\partial k_j}{\partial x}\Big), \quad
      F = I + h \sum_i b_i \frac{\partial k_i}{\partial x}.

  This agrees with automatic differentiation of :meth:`Solver.step` to rounding error (tested). The
  original MTP-GO implementation instead took a forward-Euler Jacobian :math:`I + h J_f(x)` whatever the
  solver; for RK4 at h = 0.2 s that differs from the Jacobian of the step used by up to 0.84 (single track
  model), so the covariance did not belong to the mean it was attached to. These steps are plain tensor
  operations with no data-dependent control flow: they trace and export to ONNX (``exportable``).
- **Adaptive and multistep** (``dopri5``: torchdiffeq Dormand-Prince; ``adams``: torchdiffeq
  ``implicit_adams``), integrated by ``torchdiffeq.odeint`` over ``[0, h]``. :math:`F` is obtained by
  integrating the variational equation together with the state,

  .. math::
      \dot x = f(x), \quad \dot\Phi = J_f(x)\,\Phi, \quad \Phi(0) = I, \quad F = \Phi(h),

  so it is the solver's approximation of the Jacobian of the exact flow over one step. The step-size
  control watches the state only, so the state takes exactly the steps :meth:`Solver.step` takes, and
  :math:`F` is the exact Jacobian of the discrete map on that step-size sequence (the step sizes held
  fixed, as integrating the variational equation with the same scheme gives); it differs from automatic
  differentiation of :meth:`Solver.step`, which also differentiates the step-size choice, by about the
  tolerance. Tolerances default to
  rtol 1e-4 / atol 1e-5, suited to float32 (torchdiffeq's own defaults, 1e-7 / 1e-9, are below float32
  resolution and only make the step-size control thrash). The inputs are not integrated as extra
  zero-derivative states. Note that ``implicit_adams`` is a multistep method: over a single interval
  ``[0, h]`` it has no history and torchdiffeq starts it with one RK4 (3/8 rule) step, which is what the
  paper's per-step use of it computes; pass ``step_size`` to take several sub-steps. These two are not
  exportable (data-dependent control flow).

Erratic inputs can drive the adaptive step size down without end. :func:`evaluation_budget` caps the
vector-field evaluations (and optionally the wall time) of every adaptive solve on the calling thread
until it exits, e.g. one rollout: past the cap the solve raises :class:`SolverBudgetExceeded`.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, TypeVar

import torch
from torch import Tensor
from torchdiffeq import odeint
from typing_extensions import override

from mtpgo.models.compiled import small_matmul
from mtpgo.models.entries import Matrix, Vector

__all__ = [
    "SOLVERS",
    "TABLEAUS",
    "DerivativeAndJacobian",
    "OdeintSolver",
    "RungeKuttaSolver",
    "Solver",
    "SolverBudgetExceeded",
    "Tableau",
    "evaluation_budget",
    "get_solver",
    "rk_step",
    "rk_step_entries",
]

Field = Callable[[Tensor], Tensor]
DerivativeAndJacobian = Callable[[Tensor], tuple[Tensor, Tensor]]
"""``x (..., S) -> (f(x) (..., S), J_f(x))`` with ``J_f`` broadcastable to ``(..., S, S)``."""


@dataclass(frozen=True)
class Tableau:
    """Butcher tableau of an explicit Runge-Kutta method.

    Args:
        a: strictly lower-triangular stage coefficients; row ``i`` holds ``a_i0 .. a_i(i-1)``
            (row 0 is empty).
        b: weights of the stage slopes in the update.
        c: stage times as fractions of the step, ``c_i = sum_j a_ij``.
        order: nominal order of accuracy (global error O(h^order)).
    """

    a: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]
    c: tuple[float, ...]
    order: int

    def __post_init__(self) -> None:
        stages = len(self.b)
        if len(self.a) != stages or len(self.c) != stages:
            raise ValueError(
                f"tableau needs len(a) == len(b) == len(c), got {len(self.a)}, {stages}, {len(self.c)}"
            )
        for i, row in enumerate(self.a):
            if len(row) != i:
                raise ValueError(
                    f"tableau row {i} of a must have {i} entries (explicit method), got {len(row)}"
                )
            if not math.isclose(sum(row), self.c[i], abs_tol=1e-12):
                raise ValueError(f"tableau row {i}: sum(a) = {sum(row)} differs from c = {self.c[i]}")
        if not math.isclose(sum(self.b), 1.0, abs_tol=1e-12):
            raise ValueError(f"tableau weights must sum to 1, got {sum(self.b)}")

    @property
    def stages(self) -> int:
        """Number of stages (function evaluations per step)."""
        return len(self.b)


TABLEAUS: dict[str, Tableau] = {
    "ef": Tableau(a=((),), b=(1.0,), c=(0.0,), order=1),
    "mp": Tableau(a=((), (1 / 2,)), b=(0.0, 1.0), c=(0.0, 1 / 2), order=2),
    "heun": Tableau(a=((), (1.0,)), b=(1 / 2, 1 / 2), c=(0.0, 1.0), order=2),
    "rk3": Tableau(a=((), (1 / 2,), (-1.0, 2.0)), b=(1 / 6, 2 / 3, 1 / 6), c=(0.0, 1 / 2, 1.0), order=3),
    "ssprk3": Tableau(a=((), (1.0,), (1 / 4, 1 / 4)), b=(1 / 6, 1 / 6, 2 / 3), c=(0.0, 1.0, 1 / 2), order=3),
    "rk4": Tableau(
        a=((), (1 / 2,), (0.0, 1 / 2), (0.0, 0.0, 1.0)),
        b=(1 / 6, 1 / 3, 1 / 3, 1 / 6),
        c=(0.0, 1 / 2, 1 / 2, 1.0),
        order=4,
    ),
}

# solver name -> torchdiffeq method
_ODEINT_METHODS: dict[str, str] = {"dopri5": "dopri5", "adams": "implicit_adams"}

SOLVERS: tuple[str, ...] = (*TABLEAUS, *_ODEINT_METHODS)


_T = TypeVar("_T", Tensor, Vector, Matrix)


def _weighted_sum(base: _T | None, terms: list[tuple[float, _T]]) -> _T | None:
    """``base + sum(c * t)`` skipping zero coefficients; ``None`` when there is nothing to add."""
    out = base
    for coef, term in terms:
        if coef == 0.0:
            continue
        out = coef * term if out is None else out + coef * term
    return out


def rk_step(f: Field, x: Tensor, h: float, tableau: Tableau) -> Tensor:
    """Take one explicit Runge-Kutta step.

    Args:
        f: the vector field ``x (..., S) -> dx/dt (..., S)`` (inputs closed over).
        x: state at the start of the step, shape (..., S).
        h: step size [s].
        tableau: the method.

    Returns:
        The state after the step, shape (..., S).
    """
    ks: list[Tensor] = []
    for row in tableau.a:
        stage = _weighted_sum(x, [(h * a, k) for a, k in zip(row, ks, strict=True)])
        assert stage is not None
        ks.append(f(stage))
    x_next = _weighted_sum(x, [(h * b, k) for b, k in zip(tableau.b, ks, strict=True)])
    assert x_next is not None
    return x_next


def _stages_with_jacobian(
    fj: Callable[[Any], tuple[Any, Any]],
    x: Any,
    eye: Any,
    matmul: Callable[[Any, Any], Any],
    h: float,
    tableau: Tableau,
) -> tuple[Any, Any]:
    """The stages of one explicit RK step and its exact state Jacobian (stage-wise chain rule).

    Written once for both layouts: (..., S) / (..., S, S) tensors and :mod:`mtpgo.models.entries`.
    """
    ks: list[Any] = []
    dks: list[Any] = []
    for row in tableau.a:
        stage = _weighted_sum(x, [(h * a, k) for a, k in zip(row, ks, strict=True)])
        acc = _weighted_sum(None, [(h * a, dk) for a, dk in zip(row, dks, strict=True)])
        assert stage is not None
        k, jac = fj(stage)
        ks.append(k)
        dks.append(jac if acc is None else jac + matmul(jac, acc))  # J (I + h sum_j a_ij dk_j)
    x_next = _weighted_sum(x, [(h * b, k) for b, k in zip(tableau.b, ks, strict=True)])
    jac_next = _weighted_sum(eye, [(h * b, dk) for b, dk in zip(tableau.b, dks, strict=True)])
    assert x_next is not None and jac_next is not None
    return x_next, jac_next


def _rk_step_with_jacobian(
    fj: DerivativeAndJacobian, x: Tensor, h: float, tableau: Tableau
) -> tuple[Tensor, Tensor]:
    """One explicit Runge-Kutta step and its exact state Jacobian, on (..., S) tensors."""
    eye = torch.eye(x.shape[-1], dtype=x.dtype, device=x.device)
    x_next, jac = _stages_with_jacobian(fj, x, eye, small_matmul, h, tableau)
    return x_next, jac


def rk_step_entries(
    fj: Callable[[Vector], tuple[Vector, Matrix]], x: Vector, h: float, tableau: Tableau
) -> tuple[Vector, Matrix]:
    """:func:`_rk_step_with_jacobian` on entries (:mod:`mtpgo.models.entries`; compiled steps)."""
    x_next, jac = _stages_with_jacobian(fj, x, x.identity(), Matrix.matmul, h, tableau)
    return x_next, jac


class Solver(ABC):
    """A one-step ODE solver over a step of fixed length ``h``.

    Attributes:
        name: registry name (one of :data:`SOLVERS`).
        exportable: True for fixed-step explicit methods, whose step is plain tensor operations that
            trace and export to ONNX.
    """

    name: str
    exportable: bool

    @abstractmethod
    def step(self, f: Field, x: Tensor, h: float) -> Tensor:
        """Advance ``x`` (..., S) by one step ``h`` [s] under ``dx/dt = f(x)``; returns (..., S)."""

    @abstractmethod
    def step_fused(self, fj: DerivativeAndJacobian, x: Tensor, h: float) -> tuple[Tensor, Tensor]:
        """Like :meth:`step_with_jacobian` with ``f`` and ``J_f`` evaluated together by ``fj``.

        Models whose derivative and Jacobian share work (trigonometry, an MLP forward pass) use this.
        ``F`` keeps the broadcast shape of ``J_f``: a state-independent (S, S) Jacobian gives an (S, S)
        ``F``.
        """

    def step_with_jacobian(
        self, f: Field, jac: Callable[[Tensor], Tensor], x: Tensor, h: float
    ) -> tuple[Tensor, Tensor]:
        """Advance one step and return the state Jacobian of that step.

        Args:
            f: the vector field ``x (..., S) -> (..., S)``.
            jac: its closed-form Jacobian ``x (..., S) -> (..., S, S)`` (``J[..., i, j] = df_i/dx_j``).
            x: state at the start of the step, shape (..., S).
            h: step size [s].

        Returns:
            ``x_next`` (..., S) and ``F = d x_next / d x`` (..., S, S); see the module docstring for
            which step ``F`` differentiates.
        """
        return self.step_fused(lambda s: (f(s), jac(s)), x, h)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


class RungeKuttaSolver(Solver):
    r"""Fixed-step explicit Runge-Kutta method given by a Butcher tableau.

    .. math::
        k_i = f\Big(x_k + h \sum_{j<i} a_{ij} k_j\Big), \qquad x_{k+1} = x_k + h \sum_i b_i k_i

    Args:
        name: registry name, a key of :data:`TABLEAUS`.
        tableau: the coefficients.
    """

    exportable = True

    def __init__(self, name: str, tableau: Tableau) -> None:
        self.name = name
        self.tableau = tableau

    @property
    def order(self) -> int:
        """Nominal order of the method."""
        return self.tableau.order

    @override
    def step(self, f: Field, x: Tensor, h: float) -> Tensor:
        return rk_step(f, x, h, self.tableau)

    @override
    def step_fused(self, fj: DerivativeAndJacobian, x: Tensor, h: float) -> tuple[Tensor, Tensor]:
        return _rk_step_with_jacobian(fj, x, h, self.tableau)


class SolverBudgetExceeded(RuntimeError):
    """An adaptive solve went past the evaluations or the wall time :func:`evaluation_budget` allows."""


@dataclass
class _Budget:
    max_evals: int
    deadline: float | None  # time.perf_counter() value
    used: int = 0


_budget = threading.local()


@contextlib.contextmanager
def evaluation_budget(max_evals: int, deadline: float | None = None) -> Iterator[None]:
    """Cap the adaptive solves on this thread inside the ``with`` block, all of them together.

    Args:
        max_evals: vector-field evaluations allowed in all (each one is a function evaluation of the
            motion model over the whole batch).
        deadline: ``time.perf_counter()`` value after which the next evaluation raises.

    Raises:
        SolverBudgetExceeded: from the solve that goes over (the block's solves stop there).
    """
    previous = getattr(_budget, "current", None)
    _budget.current = _Budget(max_evals, deadline)
    try:
        yield
    finally:
        _budget.current = previous


def _charge() -> None:
    """Count one evaluation against this thread's budget, if one is set."""
    budget: _Budget | None = getattr(_budget, "current", None)
    if budget is None:
        return
    budget.used += 1
    if budget.used > budget.max_evals:
        raise SolverBudgetExceeded(
            f"adaptive solver needed more than {budget.max_evals} function evaluations "
            "(inputs too erratic for its step-size control)"
        )
    if budget.deadline is not None and time.perf_counter() > budget.deadline:
        raise SolverBudgetExceeded(
            f"adaptive solver still running at its deadline ({budget.used} evaluations)"
        )


class OdeintSolver(Solver):
    """Adapter for a torchdiffeq method integrating over ``[0, h]``.

    Args:
        name: registry name (``dopri5`` or ``adams``).
        method: the torchdiffeq method name.
        rtol: relative tolerance (default 1e-4, suited to float32).
        atol: absolute tolerance (default 1e-5).
        **options: passed to torchdiffeq as ``options`` (e.g. ``step_size`` for ``implicit_adams``).
    """

    exportable = False

    def __init__(
        self, name: str, method: str, rtol: float = 1e-4, atol: float = 1e-5, **options: Any
    ) -> None:
        self.name = name
        self.method = method
        self.rtol = rtol
        self.atol = atol
        self.options = options

    def _odeint(self, rhs: Callable[[Tensor, Any], Any], y0: Any, h: float, **extra: Any) -> Any:
        ref = y0 if isinstance(y0, Tensor) else y0[0]
        t = torch.tensor([0.0, h], dtype=ref.dtype, device=ref.device)
        options = {**self.options, **extra}

        def counted(time_: Tensor, y: Any) -> Any:
            _charge()
            return rhs(time_, y)

        out = odeint(
            counted, y0, t, rtol=self.rtol, atol=self.atol, method=self.method, options=options or None
        )
        return out[-1] if isinstance(out, Tensor) else tuple(o[-1] for o in out)

    @override
    def step(self, f: Field, x: Tensor, h: float) -> Tensor:
        out: Tensor = self._odeint(lambda _t, y: f(y), x, h)
        return out

    @override
    def step_fused(self, fj: DerivativeAndJacobian, x: Tensor, h: float) -> tuple[Tensor, Tensor]:
        n = x.shape[-1]
        phi0 = torch.eye(n, dtype=x.dtype, device=x.device).expand(*x.shape, n)

        def rhs(_t: Tensor, y: tuple[Tensor, Tensor]) -> tuple[Tensor, Tensor]:
            k, jac = fj(y[0])
            return k, jac @ y[1]  # dPhi/dt = J Phi

        # error control on the state alone: the same step sizes as `step`, so the same x_next
        x_next, phi = self._odeint(rhs, (x, phi0), h, norm=lambda y: y[0].pow(2).mean().sqrt())
        return x_next, phi

    def __repr__(self) -> str:
        extra = "".join(f", {k}={v!r}" for k, v in self.options.items())
        return f"OdeintSolver({self.name!r}, rtol={self.rtol:g}, atol={self.atol:g}{extra})"


def get_solver(name: str, **options: Any) -> Solver:
    """Build a solver by registry name.

    Args:
        name: one of :data:`SOLVERS`.
        **options: only for ``dopri5`` and ``adams``: ``rtol``, ``atol`` and torchdiffeq options.

    Raises:
        ValueError: for an unknown name (the message lists the valid ones), or options given to a
            fixed-step method.
    """
    if name in TABLEAUS:
        if options:
            raise ValueError(
                f"solver {name!r} is a fixed-step explicit method and takes no options, got {sorted(options)}"
            )
        return RungeKuttaSolver(name, TABLEAUS[name])
    if name in _ODEINT_METHODS:
        return OdeintSolver(name, _ODEINT_METHODS[name], **options)
    raise ValueError(f"unknown solver {name!r}; valid solvers: {', '.join(SOLVERS)}")
