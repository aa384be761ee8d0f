"""Baselines without learning.

Constant velocity and acceleration (paper section VII), and the classical constant turn rate and
velocity (CTRV) and constant turn rate and acceleration (CTRA) models.

All four ignore their inputs; the predictor rolls them out with zero input and a constant process-noise
covariance fitted on the training split (:func:`mtpgo.training.evaluate.fit_baseline_noise`).
"""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import Tensor
from typing_extensions import override

from mtpgo.models.entries import Entry, Matrix, Vector
from mtpgo.models.motion._tensor import safe_hypot, wrap_angle
from mtpgo.models.motion.base import MotionModel
from mtpgo.models.motion.implied import Implied
from mtpgo.models.motion.integrators import DoubleIntegrator, IntegratorModel, TripleIntegrator

__all__ = ["ConstantAcceleration", "ConstantTurnRate", "ConstantVelocity", "TurnRateAcceleration"]


class _ZeroInput(IntegratorModel):
    """An integrator rolled out with zero input: the inputs are ignored, bounded to 0, implied by nothing."""

    learnable = False
    default_bounds = (0.0, 0.0)

    @classmethod
    @override
    def implied_inputs(cls, a: Tensor, b: Tensor, length: Tensor) -> Implied | None:
        """None: the inputs are ignored."""
        return None

    @override
    def _inputs(self, state: Tensor, u: Tensor) -> Tensor:
        return torch.zeros_like(u)


class ConstantVelocity(_ZeroInput, DoubleIntegrator):
    r"""CV: the 2XI model with zero input; the inputs are ignored and bounded to 0.

    .. math::
        \dot x = v_x, \quad \dot y = v_y, \quad \dot v_x = 0, \quad \dot v_y = 0

    Process noise (if a caller gives one) enters ``vx, vy``: a white-noise-acceleration model.
    """

    name = "cv"
    offset_kinematics = None


class ConstantAcceleration(_ZeroInput, TripleIntegrator):
    r"""CA: the 3XI model with zero input; the inputs are ignored and bounded to 0.

    .. math::
        \dot x = v_x, \ \dot y = v_y, \ \dot v_x = a_x, \ \dot v_y = a_y, \
        \dot a_x = 0, \ \dot a_y = 0

    Process noise (if a caller gives one) enters ``ax, ay``: a white-noise-jerk model.
    """

    name = "ca"


class TurnRateAcceleration(MotionModel):
    r"""CTRA: constant turn rate and constant acceleration along the heading.

    .. math::
        \dot x = v\cos\psi, \ \dot y = v\sin\psi, \ \dot\psi = \omega, \ \dot v = a, \
        \dot a = 0, \ \dot\omega = 0

    States ``x, y`` [m], ``psi`` [rad], ``v`` [m/s], ``a`` [m/s^2], ``omega`` [rad/s]. At t0 the
    heading is the data's ``psi``, the speed that of the velocity, ``a`` the acceleration along the
    heading and :math:`\omega = a_{lat} v / (v^2 + \varepsilon^2)` from the acceleration across it
    (:math:`a_{lat}/v`, kept finite near standstill; ``speed_floor`` :math:`\varepsilon` = 1 m/s as in
    CL). Process noise enters ``omega`` (yaw acceleration [rad/s^2], ``sigma1``) and ``a`` (jerk
    [m/s^3], ``sigma2``). The inputs are ignored.
    """

    name = "ctra"
    state_names: ClassVar[tuple[str, ...]] = ("x", "y", "psi", "v", "a", "omega")
    input_names = ("yaw_accel", "jerk")
    input_states = ("omega", "a")
    default_bounds = (0.0, 0.0)
    learnable = False
    has_velocity = True
    speed_floor: ClassVar[float] = 1.0
    accelerates: ClassVar[bool] = True

    @override
    def entries(
        self, state: Vector, u1: Tensor, u2: Tensor, static: tuple[Tensor, ...]
    ) -> tuple[Vector, Matrix]:
        psi, v, omega = state.at(2), state.at(3), state.at(len(state) - 1)
        cos, sin = torch.cos(psi), torch.sin(psi)
        vc, vs = v * cos, v * sin
        n = self.num_states
        rows: list[list[Entry]] = [[0.0] * n for _ in range(n)]
        rows[0][2:4] = [-vs, cos]
        rows[1][2:4] = [vc, sin]
        rows[2][n - 1] = 1.0  # psi' = omega
        if self.accelerates:
            rows[3][4] = 1.0  # v' = a
            f = Vector([vc, vs, omega, state.at(4), 0.0, 0.0])
        else:
            f = Vector([vc, vs, omega, 0.0, 0.0])
        return f, Matrix(rows)

    @override
    def initial_state(self, kin: Tensor, static: Tensor) -> Tensor:
        """``[x, y, psi, v, (a,) omega]`` from the t0 kinematics (see the class docstring)."""
        psi = kin[..., 6]
        cos, sin = torch.cos(psi), torch.sin(psi)
        ax, ay = kin[..., 4], kin[..., 5]
        speed = safe_hypot(kin[..., 2], kin[..., 3])
        omega = (ay * cos - ax * sin) * speed / (speed * speed + self.speed_floor**2)
        middle = [ax * cos + ay * sin] if self.accelerates else []
        return torch.stack([kin[..., 0], kin[..., 1], psi, speed, *middle, omega], dim=-1)

    @override
    def kinematics(self, state: Tensor, static: Tensor) -> Tensor:
        """Velocity along the heading; acceleration ``a`` along it plus ``v omega`` across it."""
        x, y, psi, v, omega = state[..., 0], state[..., 1], state[..., 2], state[..., 3], state[..., -1]
        a = state[..., 4] if self.accelerates else torch.zeros_like(v)
        cos, sin = torch.cos(psi), torch.sin(psi)
        a_lat = v * omega
        ax, ay = a * cos - a_lat * sin, a * sin + a_lat * cos
        return torch.stack([x, y, v * cos, v * sin, ax, ay, wrap_angle(psi)], dim=-1)


class ConstantTurnRate(TurnRateAcceleration):
    r"""CTRV: constant turn rate and constant speed, CTRA without the acceleration state.

    .. math::
        \dot x = v\cos\psi, \ \dot y = v\sin\psi, \ \dot\psi = \omega, \ \dot v = 0, \
        \dot\omega = 0

    Process noise enters ``omega`` (yaw acceleration [rad/s^2], ``sigma1``) and ``v`` (acceleration
    [m/s^2], ``sigma2``).
    """

    name = "ctrv"
    state_names = ("x", "y", "psi", "v", "omega")
    input_names = ("yaw_accel", "a")
    input_states = ("omega", "v")
    accelerates = False
