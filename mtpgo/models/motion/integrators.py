"""Pure-integrator motion models (paper section V-A): the inputs drive the highest derivative."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import torch
from torch import Tensor
from typing_extensions import override

from mtpgo.models.motion._tensor import safe_atan2
from mtpgo.models.motion.base import MotionModel
from mtpgo.models.motion.implied import AX, AY, VX, VY, Implied, always
from mtpgo.models.solvers import RungeKuttaSolver, Solver, Tableau
from mtpgo.scene import DT, KINEMATICS

__all__ = ["DoubleIntegrator", "IntegratorModel", "SingleIntegrator", "TripleIntegrator"]


class IntegratorModel(MotionModel):
    r"""Chain of integrators per axis; the states are a prefix of ``mtpgo.scene.KINEMATICS``.

    .. math::
        \dot x_i = x_{i+2} \quad (i < S - 2), \qquad
        (\dot x_{S-2}, \dot x_{S-1}) = (u_1, u_2)

    The state Jacobian is the constant nilpotent shift :math:`A` (``linear = True``), so :math:`F` is a
    constant matrix (:math:`e^{hA}` for RK methods of order >= S/2 - 1) with no per-sample work.

    With :math:`\dot x = A x + B u` linear and ``u`` constant over the step, an explicit Runge-Kutta
    step is itself linear, :math:`x_{k+1} = \Phi x_k + \Gamma u_k`, with :math:`\Phi = F`. Those
    matrices are computed once per tableau and step (:meth:`discrete`), and the step is two small
    matrix products instead of the solver's stages (the same map; in an exported graph 2 nodes
    instead of about 170 per step).
    """

    linear = True
    _shift: Tensor

    def __init__(self, bounds: tuple[float, float] | None = None) -> None:
        super().__init__(bounds)
        if self.state_names != KINEMATICS[: self.num_states]:
            raise TypeError(f"{type(self).__name__}: integrator states must be a prefix of {KINEMATICS}")
        n = self.num_states
        shift = torch.zeros(n, n)
        shift[torch.arange(n - 2), torch.arange(2, n)] = 1.0
        self.register_buffer("_shift", shift)
        self._discrete: dict[tuple[Tableau, float], tuple[Tensor, Tensor]] = {}

    def _inputs(self, state: Tensor, u: Tensor) -> Tensor:  # noqa: ARG002 (hook)
        """The inputs as they enter the highest derivatives (baselines override: zero)."""
        return u

    @override
    def derivative(self, state: Tensor, u: Tensor, static: Tensor) -> Tensor:
        u = self._inputs(state, u)
        lead = torch.broadcast_shapes(state.shape[:-1], u.shape[:-1])
        return torch.cat([state[..., 2:].expand(*lead, -1), u.expand(*lead, 2)], dim=-1)

    @override
    def derivative_and_jacobian(self, state: Tensor, u: Tensor, static: Tensor) -> tuple[Tensor, Tensor]:
        return self.derivative(state, u, static), self._shift.to(state.dtype)

    def discrete(self, tableau: Tableau, dt: float) -> tuple[Tensor, Tensor]:
        r""":math:`(\Phi, \Gamma)` of one explicit RK step of length ``dt``, float64 (S, S) and (S, 2).

        The stages of the augmented system :math:`z = (x, u)`, :math:`\dot z = M z`, are
        :math:`K_i = M (I + h \sum_{j<i} a_{ij} K_j)` and the step is :math:`I + h \sum_i b_i K_i`.
        """
        key = (tableau, float(dt))
        cached = self._discrete.get(key)
        if cached is None:
            n = self.num_states
            m = np.zeros((n + 2, n + 2))
            m[:n, :n] = self._shift.cpu().numpy()
            m[n - 2, n], m[n - 1, n + 1] = 1.0, 1.0
            eye = np.eye(n + 2)
            ks: list[np.ndarray] = []
            for row in tableau.a:
                ks.append(
                    m @ (eye + dt * sum((a * k for a, k in zip(row, ks, strict=True)), np.zeros_like(m)))
                )
            step = eye + dt * sum((b * k for b, k in zip(tableau.b, ks, strict=True)), np.zeros_like(m))
            with torch.inference_mode(False):  # a normal tensor even when first asked for in inference
                cached = (torch.from_numpy(step[:n, :n].copy()), torch.from_numpy(step[:n, n:].copy()))
            self._discrete[key] = cached
        return cached

    @override
    def prepare(self, solver: Solver, dt: float) -> None:
        if isinstance(solver, RungeKuttaSolver):
            self.discrete(solver.tableau, dt)

    def _step(
        self, state: Tensor, u: Tensor, static: Tensor, solver: Solver, dt: float
    ) -> tuple[Tensor, Tensor]:
        if not isinstance(solver, RungeKuttaSolver):  # adaptive steps are not one fixed linear map
            return super()._step(state, u, static, solver, dt)
        phi, gamma = (t.to(device=state.device, dtype=state.dtype) for t in self.discrete(solver.tableau, dt))
        return state @ phi.T + self._inputs(state, u) @ gamma.T, phi

    @override
    def initial_state(self, kin: Tensor, static: Tensor) -> Tensor:
        return kin[..., : self.num_states]

    @override
    def kinematics(self, state: Tensor, static: Tensor) -> Tensor:
        """States copied, missing ones 0; ``psi`` is the velocity direction where velocity is a state."""
        n = self.num_states
        zeros = state.new_zeros((*state.shape[:-1], 6 - n))
        psi = safe_atan2(state[..., 3], state[..., 2]) if n >= 4 else state.new_zeros(state.shape[:-1])
        return torch.cat([state, zeros, psi.unsqueeze(-1)], dim=-1)


class SingleIntegrator(IntegratorModel):
    r"""1XI: the network sets the velocity.

    .. math::
        \dot x = u_1, \qquad \dot y = u_2

    Inputs: ``u1 = vx``, ``u2 = vy`` [m/s]; default bounds 12 and 60 m/s (the original's; the lateral
    bound is loose). States ``x, y`` [m].
    """

    name = "1xi"
    state_names = ("x", "y")
    input_names = ("vx", "vy")
    input_states = ("x", "y")
    default_bounds = (12.0, 60.0)
    offset_kinematics: ClassVar[tuple[str, str] | None] = ("vx", "vy")

    @classmethod
    @override
    def implied_inputs(cls, a: Tensor, b: Tensor, length: Tensor) -> Implied | None:
        """The recorded velocity ``vx, vy`` [m/s]."""
        return b[:, VX], b[:, VY], always(length)


class DoubleIntegrator(IntegratorModel):
    r"""2XI: the network sets the acceleration.

    .. math::
        \dot x = v_x, \quad \dot y = v_y, \quad \dot v_x = u_1, \quad \dot v_y = u_2

    Inputs: ``u1 = ax``, ``u2 = ay`` [m/s^2]; default bounds 8 and 10. States ``x, y`` [m],
    ``vx, vy`` [m/s].
    """

    name = "2xi"
    state_names = ("x", "y", "vx", "vy")
    input_names = ("ax", "ay")
    input_states = ("vx", "vy")
    default_bounds = (8.0, 10.0)
    offset_kinematics: ClassVar[tuple[str, str] | None] = ("ax", "ay")
    has_velocity = True

    @classmethod
    @override
    def implied_inputs(cls, a: Tensor, b: Tensor, length: Tensor) -> Implied | None:
        """The recorded acceleration ``ax, ay`` [m/s^2]."""
        return b[:, AX], b[:, AY], always(length)


class TripleIntegrator(IntegratorModel):
    r"""3XI: the network sets the jerk.

    .. math::
        \dot x = v_x, \ \dot y = v_y, \ \dot v_x = a_x, \ \dot v_y = a_y, \
        \dot a_x = u_1, \ \dot a_y = u_2

    Inputs: ``u1 = jx``, ``u2 = jy`` [m/s^3]; default bounds 18 and 22. States ``x, y`` [m],
    ``vx, vy`` [m/s], ``ax, ay`` [m/s^2].
    """

    name = "3xi"
    state_names = ("x", "y", "vx", "vy", "ax", "ay")
    input_names = ("jx", "jy")
    input_states = ("ax", "ay")
    default_bounds = (18.0, 22.0)
    has_velocity = True

    @classmethod
    def implied_inputs(cls, a: Tensor, b: Tensor, length: Tensor) -> Implied | None:
        """The jerk, acceleration differences over ``DT`` [m/s^3]."""
        return (b[:, AX] - a[:, AX]) / DT, (b[:, AY] - a[:, AY]) / DT, always(length)
