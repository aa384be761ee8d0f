r"""The motion-model base class: input clamping, the solver call and the EKF time update.

A motion model is a controllable ODE :math:`\dot x = f(x, u; s)` with state ``x`` (positions first),
input ``u = [u1, u2]`` predicted by the network (held constant over a step) and per-agent static
parameters ``s`` (the single-track model's axle distances; empty for the others). A subclass declares its
facts as class attributes and implements :meth:`MotionModel.derivative`,
:meth:`MotionModel.state_jacobian` (closed form), :meth:`MotionModel.initial_state` and
:meth:`MotionModel.kinematics`; everything else lives here.

Shapes: ``state`` (..., S), ``u`` (..., 2), ``static`` (..., P) broadcastable against them (typically
state (N, M, S) for N agents and M mixture components, static (N, 1, P)).
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from typing import TYPE_CHECKING, ClassVar

import torch
from torch import Tensor, nn
from typing_extensions import override

from mtpgo.models.compiled import Compiled
from mtpgo.models.ekf import covariance_update, reference_jacobian
from mtpgo.models.entries import Matrix, Vector, sandwich
from mtpgo.models.motion.implied import Implied
from mtpgo.models.solvers import RungeKuttaSolver, Solver, Tableau, rk_step_entries
from mtpgo.scene import KINEMATICS

if TYPE_CHECKING:
    from mtpgo.models.config import ModelConfig

__all__ = ["JACOBIANS", "MotionModel"]

JACOBIANS: tuple[str, ...] = ("closed", "autodiff")

# The compiled steps of every model, per (solver, dt); outside the module, so it copies and pickles as before.
_COMPILED_STEPS: weakref.WeakKeyDictionary[
    MotionModel, dict[tuple[int, float], Compiled[..., tuple[Tensor, Tensor]]]
] = weakref.WeakKeyDictionary()


class MotionModel(nn.Module):
    r"""Base class of the differentially constrained motion models.

    Class attributes (the facts a subclass declares):
        name: registry name.
        state_names: state variables, ``x`` and ``y`` first.
        input_names: the two inputs ``u1, u2``.
        input_states: the states where ``u1`` and ``u2`` enter (their process noise enters there too).
        default_bounds: symmetric input bounds ``(b1, b2)``, :math:`|u_i| \le b_i`, in the inputs' units.
        static_names: per-agent static parameters (empty for most models).
        learnable: False for the baselines, whose inputs are ignored (no network needed).
        linear: True when :math:`f` is affine in the state, so its Jacobian is a constant (S, S) matrix
            and so is :math:`F` (no per-sample Jacobian work).
        offset_kinematics: for models whose inputs are kinematic quantities, their names in
            ``mtpgo.scene.KINEMATICS`` (1XI: ``vx, vy``); :meth:`input_offset` reads them at t0
            (the orientation models override it: acceleration along and across the heading).
        has_velocity: the state holds a velocity, so :meth:`kinematics` reports the speed and
            heading that the training loss's speed/yaw term supervises.

    Classmethods a subclass may override: :meth:`from_config` (its constructor arguments from a
    ``ModelConfig``) and :meth:`implied_inputs` (the inputs recorded kinematics imply, which set the
    input bounds; without it the model keeps ``default_bounds``).

    Args:
        bounds: input bounds ``(b1, b2)`` overriding ``default_bounds``; both must be >= 0.
    """

    name: ClassVar[str]
    state_names: ClassVar[tuple[str, ...]]
    input_names: ClassVar[tuple[str, str]]
    input_states: ClassVar[tuple[str, str]]
    default_bounds: ClassVar[tuple[float, float]]
    static_names: ClassVar[tuple[str, ...]] = ()
    learnable: ClassVar[bool] = True
    linear: ClassVar[bool] = False
    offset_kinematics: ClassVar[tuple[str, str] | None] = None
    has_velocity: ClassVar[bool] = False

    bounds: Tensor
    noise_selector: Tensor

    def __init__(self, bounds: tuple[float, float] | None = None) -> None:
        super().__init__()
        cls = type(self)
        if (
            cls.derivative_and_jacobian is MotionModel.derivative_and_jacobian
            and cls.state_jacobian is MotionModel.state_jacobian
            and not self.has_entries
        ):
            raise TypeError(
                f"{cls.__name__} must implement entries, state_jacobian or derivative_and_jacobian"
            )
        b = self.default_bounds if bounds is None else tuple(float(v) for v in bounds)
        if len(b) != 2 or min(b) < 0:
            raise ValueError(f"bounds must be two non-negative numbers (b1, b2), got {bounds!r}")
        self.register_buffer("bounds", torch.tensor(b, dtype=torch.float32))
        selector = torch.zeros(self.num_states, 2)
        for col, state in enumerate(self.input_states):
            selector[self.state_names.index(state), col] = 1.0
        self.register_buffer("noise_selector", selector)

    @classmethod
    def from_config(cls, config: ModelConfig) -> MotionModel:
        """The model a ``ModelConfig`` describes (its ``input_bounds``; subclasses read more fields)."""
        return cls(config.input_bounds)

    @classmethod
    def implied_inputs(cls, a: Tensor, b: Tensor, length: Tensor) -> Implied | None:  # noqa: ARG003 (hook)
        """The inputs ``(u1, u2, valid)`` (P,) that drove this model from ``a`` to ``b``.

        ``a`` and ``b`` (P, 7) are consecutive observed kinematics, ``DT`` apart, of agents of ``length``
        (P,) [m] (:mod:`mtpgo.models.motion.implied`); ``None``: no physical meaning (keep
        ``default_bounds``).
        """
        return None

    @property
    def has_entries(self) -> bool:
        """Whether the model writes its field as :meth:`entries` (then its tensor forms derive from it)."""
        return type(self).entries is not MotionModel.entries

    @property
    def num_states(self) -> int:
        """Number of states S."""
        return len(self.state_names)

    @override
    def extra_repr(self) -> str:
        b1, b2 = self.bounds.tolist()
        return f"name={self.name!r}, states={self.state_names}, bounds=({b1:g}, {b2:g})"

    # --- inputs and parameters -------------------------------------------------------------------------
    def clamp(self, u: Tensor) -> Tensor:
        r"""HardTanh per input: :math:`u_i \mapsto \min(\max(u_i, -b_i), b_i)`; u (..., 2) -> (..., 2)."""
        bounds = self.bounds.to(u.dtype)
        return torch.minimum(torch.maximum(u, -bounds), bounds)

    def input_offset(self, kin: Tensor) -> Tensor | None:
        """The inputs the kinematics ``kin`` (..., 7) imply (..., 2), or ``None`` (no such inputs).

        ``ModelConfig.input_offset`` adds them to the network's inputs, u = HardTanh(u0 + b * z).
        """
        if self.offset_kinematics is None:
            return None
        i, j = (KINEMATICS.index(name) for name in self.offset_kinematics)
        return torch.stack([kin[..., i], kin[..., j]], dim=-1)

    def prepare(self, solver: Solver, dt: float) -> None:
        """Build what :meth:`propagate` caches for ``solver`` and ``dt`` (a hook; nothing by default).

        Called before a rollout, so that a compiled step finds the cache filled rather than filling it
        while it is traced (its tensors would be the traced graph's, inference tensors in inference).
        """

    def static_params(self, length: Tensor, width: Tensor, kin: Tensor | None = None) -> Tensor:  # noqa: ARG002 (hook)
        """Static parameters from the vehicle's size (and, for some models, its t0 kinematics).

        Args:
            length: vehicle length [m], shape (...,).
            width: vehicle width [m], shape (...,).
            kin: (..., 7) kinematics at prediction time, for models whose parameters need them (the
                relative NODE1/NODE2 of ``ModelConfig.input_offset``); ignored by the others.

        Returns:
            (..., len(static_names)); empty last dimension for models without static parameters.
        """
        return length.new_zeros((*length.shape, len(self.static_names)))

    def initial_state(self, kin: Tensor, static: Tensor) -> Tensor:
        """State at prediction time from kinematics ``kin`` (..., 7) in ``mtpgo.scene.KINEMATICS`` order."""
        raise NotImplementedError

    def kinematics(self, state: Tensor, static: Tensor) -> Tensor:
        """``[x, y, vx, vy, ax, ay, psi]`` (..., 7) reconstructed from ``state`` (0 where undefined)."""
        raise NotImplementedError

    def positions(self, state: Tensor) -> Tensor:
        """Planar positions ``(x, y)`` [m], (..., S) -> (..., 2)."""
        return state[..., :2]

    # --- dynamics --------------------------------------------------------------------------------------
    def derivative(self, state: Tensor, u: Tensor, static: Tensor) -> Tensor:
        """The vector field :math:`f(x, u; s)`, shape (..., S) (from :meth:`entries` where written so)."""
        if not self.has_entries:
            raise NotImplementedError
        f, _ = self.entries(Vector.of(state), u[..., 0], u[..., 1], tuple(static.unbind(-1)))
        return f.tensor(state)

    def state_jacobian(self, state: Tensor, u: Tensor, static: Tensor) -> Tensor:
        r"""Closed-form :math:`\partial f / \partial x`, shape (..., S, S) (``J[..., i, j] = df_i/dx_j``)."""
        _, jac = self.derivative_and_jacobian(state, u, static)
        shape = torch.broadcast_shapes(state.shape[:-1], u.shape[:-1], static.shape[:-1])
        return jac.expand(*shape, self.num_states, self.num_states)

    def derivative_and_jacobian(self, state: Tensor, u: Tensor, static: Tensor) -> tuple[Tensor, Tensor]:
        r""":math:`f` and :math:`\partial f/\partial x` together, sharing work.

        The Jacobian is only broadcastable to (..., S, S): linear models return their constant (S, S)
        matrix. Models with :meth:`entries` get it stacked from there; the others override this (or
        :meth:`state_jacobian`, never both defaults).
        """
        if self.has_entries:
            f, jac = self.entries(Vector.of(state), u[..., 0], u[..., 1], tuple(static.unbind(-1)))
            return f.tensor(state), jac.tensor(state)
        return self.derivative(state, u, static), self.state_jacobian(state, u, static)

    def entries(
        self, state: Vector, u1: Tensor, u2: Tensor, static: tuple[Tensor, ...]
    ) -> tuple[Vector, Matrix]:
        r""":math:`f` and :math:`\partial f/\partial x` entry by entry (:mod:`mtpgo.models.entries`).

        The field's one formula for models that write it so (the orientation models, CTRV, CTRA):
        constants where they are known when traced (``0.0`` for the Jacobian's structural zeros), so
        compiled steps skip them. ``state`` holds tensors (...,), ``static`` the P static parameters.
        """
        raise NotImplementedError

    def noise_gain(self, dt: float) -> Tensor:
        r"""Process-noise gain :math:`G = \Delta t\,E`, shape (S, 2).

        ``E`` selects the states in :attr:`input_states`: column 0 (noise of ``u1``) is 1 at the state
        ``u1`` drives, column 1 at the state ``u2`` drives.
        """
        return dt * self.noise_selector

    def step(
        self, state: Tensor, u: Tensor, static: Tensor, solver: Solver, dt: float
    ) -> tuple[Tensor, Tensor]:
        r"""One solver step with its state-transition matrix.

        Args:
            state: (..., S).
            u: inputs (..., 2), already clamped; constant over the step.
            static: (..., P), broadcastable.
            solver: the integrator.
            dt: step [s].

        Returns:
            next state (..., S) and :math:`F = \partial x_{k+1} / \partial x_k` (..., S, S).
        """
        x_next, jac = self._step(state, u, static, solver, dt)
        return x_next, jac.expand(*x_next.shape, x_next.shape[-1])

    def _step(
        self, state: Tensor, u: Tensor, static: Tensor, solver: Solver, dt: float
    ) -> tuple[Tensor, Tensor]:
        return solver.step_fused(lambda s: self.derivative_and_jacobian(s, u, static), state, dt)

    def _batched_propagate(
        self, solver: Solver, dt: float
    ) -> Callable[[Tensor, Tensor, Tensor, Tensor, Tensor], tuple[Tensor, Tensor]]:
        """:meth:`_propagate_closed` of ``solver`` and ``dt``, compiled where that pays.

        Compiled for the nonlinear models with the Runge-Kutta solvers (stages, Jacobian products and
        the covariance update are ~100 small ops per step), else plain.
        """
        if self.linear or not solver.exportable or torch.compiler.is_compiling():
            # adaptive solvers: data-dependent control flow; compiling: inside a compiled region
            return lambda *args: self._propagate_closed(*args, solver=solver, dt=dt)
        steps = _COMPILED_STEPS.setdefault(self, {})
        key = (id(solver), float(dt))
        if key not in steps:

            def step(
                state: Tensor, cov: Tensor, u: Tensor, q: Tensor, static: Tensor
            ) -> tuple[Tensor, Tensor]:
                return self._propagate_closed(state, cov, u, q, static, solver=solver, dt=dt)

            steps[key] = Compiled(step)  # ~100 ops: faster compiled even for one scene
        return steps[key]

    def _propagate_closed(
        self, state: Tensor, cov: Tensor, u: Tensor, q: Tensor, static: Tensor, *, solver: Solver, dt: float
    ) -> tuple[Tensor, Tensor]:
        """The EKF time update with the closed-form Jacobian; entry by entry inside compiled regions."""
        if torch.compiler.is_compiling() and self.has_entries and isinstance(solver, RungeKuttaSolver):
            return self._propagate_entries(state, cov, u, q, static, solver.tableau, dt)
        x_next, jac = self._step(state, u, static, solver, dt)
        return x_next, covariance_update(cov, jac, self.noise_gain(dt).to(q.dtype), q)

    def _propagate_entries(
        self, state: Tensor, cov: Tensor, u: Tensor, q: Tensor, static: Tensor, tableau: Tableau, dt: float
    ) -> tuple[Tensor, Tensor]:
        r""":meth:`_propagate_closed` on :mod:`mtpgo.models.entries`: the same formulas, other layout.

        The gain :math:`G = \Delta t\,E` is :meth:`noise_gain`'s, as constants.
        """
        u1, u2 = u.unbind(-1)
        params = tuple(static.unbind(-1))
        x_next, jac = rk_step_entries(
            lambda s: self.entries(s, u1, u2, params), Vector.of(state), dt, tableau
        )
        gain = Matrix([[dt if name == s else 0.0 for s in self.input_states] for name in self.state_names])
        out = sandwich(jac, Matrix.symmetric(cov)) + sandwich(gain, Matrix.symmetric(q))
        return x_next.tensor(state), out.tensor(cov)

    def propagate(
        self,
        state: Tensor,
        cov: Tensor,
        u: Tensor,
        q: Tensor,
        static: Tensor,
        solver: Solver,
        dt: float,
        jacobian: str = "closed",
    ) -> tuple[Tensor, Tensor]:
        r"""EKF time update.

        .. math::
            x_{k+1} = \Phi_h(x_k, u_k), \qquad P_{k+1} = F P_k F^\top + G Q_k G^\top

        with :math:`\Phi_h` the solver's step, :math:`F` its state Jacobian and :math:`G` from
        :meth:`noise_gain`.

        Args:
            state: (..., S).
            cov: state covariance (..., S, S).
            u: inputs (..., 2), already clamped.
            q: process-noise covariance of the inputs (..., 2, 2).
            static: (..., P), broadcastable.
            solver: the integrator.
            dt: step [s].
            jacobian: ``"closed"`` (closed form through the solver stages, exportable) or ``"autodiff"``
                (reference: ``torch.func`` jacobian of the one-step map, for tests and benchmarks).

        Returns:
            next state (..., S) and covariance (..., S, S), symmetric.
        """
        if jacobian == "closed":
            return self._batched_propagate(solver, dt)(state, cov, u, q, static)
        if jacobian == "autodiff":
            x_next = solver.step(lambda s: self.derivative(s, u, static), state, dt)
            jac = reference_jacobian(
                lambda s, u_, p: solver.step(lambda x: self.derivative(x, u_, p), s, dt),
                state,
                u,
                static,
                batched=solver.exportable,
            )
        else:
            raise ValueError(f"unknown jacobian {jacobian!r}; valid: {', '.join(JACOBIANS)}")
        return x_next, covariance_update(cov, jac, self.noise_gain(dt).to(q.dtype), q)
