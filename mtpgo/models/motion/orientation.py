"""Orientation-based motion models (paper section V-B): states ``x, y, psi, v``, ``dv/dt = u2``."""

from __future__ import annotations

import math
from typing import ClassVar

import torch
from torch import Tensor
from typing_extensions import override

from mtpgo.models.entries import Entry, Matrix, Vector
from mtpgo.models.motion._tensor import safe_hypot, wrap_angle
from mtpgo.models.motion.base import MotionModel
from mtpgo.models.motion.implied import MIN_SPEED, Implied, always, mean_speed, moving, speed_rate, yaw_rate

__all__ = ["Curvature", "Curvilinear", "OrientationModel", "SingleTrack", "Unicycle"]


class OrientationModel(MotionModel):
    r"""Heading-and-speed model with a model-specific turn rate :math:`\chi`.

    .. math::
        \dot x = v\cos\psi, \quad \dot y = v\sin\psi, \quad \dot\psi = \chi(v, u_1),
        \quad \dot v = u_2

    States: ``x, y`` [m], ``psi`` [rad] (yaw, unwrapped), ``v`` [m/s] (signed speed). Input ``u2`` is
    the longitudinal acceleration [m/s^2]; ``u1`` drives ``psi`` and ``u2`` drives ``v``, which is where
    their process noise enters. Subclasses define :meth:`turn_rate`.
    """

    state_names = ("x", "y", "psi", "v")
    input_states = ("psi", "v")
    has_velocity = True

    def turn_rate(self, v: Tensor, u1: Tensor) -> tuple[Entry, Entry]:
        r""":math:`\chi(v, u_1)` and :math:`\partial\chi/\partial v`, shapes (...,) (or constants)."""
        raise NotImplementedError

    @override
    def entries(
        self, state: Vector, u1: Tensor, u2: Tensor, static: tuple[Tensor, ...]
    ) -> tuple[Vector, Matrix]:
        psi, v = state.at(2), state.at(3)
        cos, sin = torch.cos(psi), torch.sin(psi)
        chi, dchi_dv = self.turn_rate(v, u1)
        vc, vs = v * cos, v * sin
        f = Vector([vc, vs, chi, u2])
        jac = Matrix([[0.0, 0.0, -vs, cos], [0.0, 0.0, vc, sin], [0.0, 0.0, 0.0, dchi_dv], [0.0] * 4])
        return f, jac

    def input_offset(self, kin: Tensor) -> Tensor | None:
        """``(u1_0, a_0)``, the inputs the t0 kinematics imply.

        The t0 acceleration along the heading ``psi`` for ``u2``, and :meth:`turn_offset` of the
        acceleration across it for ``u1``.
        """
        cos, sin = torch.cos(kin[..., 6]), torch.sin(kin[..., 6])
        ax, ay = kin[..., 4], kin[..., 5]
        return torch.stack([self.turn_offset(ay * cos - ax * sin), ax * cos + ay * sin], dim=-1)

    def turn_offset(self, a_lat: Tensor) -> Tensor:
        """``u1`` implied by the t0 lateral acceleration: 0 (straight on; CL overrides).

        The others would divide by the speed (yaw rate a/v, curvature a/v^2) and blow up near
        standstill.
        """
        return torch.zeros_like(a_lat)

    @override
    def initial_state(self, kin: Tensor, static: Tensor) -> Tensor:
        """``[x, y, psi, |(vx, vy)|]``: heading from ``kin``'s ``psi``, speed from the velocity (>= 0)."""
        speed = safe_hypot(kin[..., 2], kin[..., 3])
        return torch.stack([kin[..., 0], kin[..., 1], kin[..., 6], speed], dim=-1)

    @override
    def kinematics(self, state: Tensor, static: Tensor) -> Tensor:
        """``vx = v cos psi``, ``vy = v sin psi``, ``ax = ay = 0`` (they need ``u``), ``psi`` wrapped."""
        x, y, psi, v = state.unbind(-1)
        z = torch.zeros_like(v)
        return torch.stack([x, y, v * torch.cos(psi), v * torch.sin(psi), z, z, wrap_angle(psi)], dim=-1)


class Curvilinear(OrientationModel):
    r"""CL, curvilinear motion: ``u1`` is the acceleration normal to the path [m/s^2].

    .. math::
        \dot\psi = \frac{u_1}{v} \approx \frac{u_1\, v}{v^2 + \varepsilon^2}

    The right-hand form is used: it equals :math:`u_1/v` to within :math:`\varepsilon^2/v^2` for
    :math:`|v| \gg \varepsilon` (1 % at 10 m/s), is smooth and odd in :math:`v`, and goes to 0 as the
    vehicle stops instead of diverging; its largest turn rate is :math:`|u_1|/(2\varepsilon)` at
    :math:`|v| = \varepsilon`. ``speed_floor`` :math:`\varepsilon` = 1 m/s. Default bounds 10 m/s^2
    (``u1``) and 8 m/s^2 (``u2``).
    """

    name = "cl"
    input_names = ("a_lat", "a")
    default_bounds = (10.0, 8.0)
    speed_floor: ClassVar[float] = 1.0

    @classmethod
    @override
    def implied_inputs(cls, a: Tensor, b: Tensor, length: Tensor) -> Implied | None:
        """``v * yaw rate`` and the speed rate, where the vehicle moves (a heading is defined)."""
        return mean_speed(a, b) * yaw_rate(a, b), speed_rate(a, b), moving(a, b)

    def turn_offset(self, a_lat: Tensor) -> Tensor:
        """CL's ``u1`` is the lateral acceleration itself."""
        return a_lat

    @override
    def turn_rate(self, v: Tensor, u1: Tensor) -> tuple[Entry, Entry]:
        eps2 = self.speed_floor**2
        den = v * v + eps2
        return u1 * v / den, u1 * (eps2 - v * v) / (den * den)


class Curvature(OrientationModel):
    r"""CT, curvature: ``u1`` is the curvature of the path [1/m].

    .. math::
        \dot\psi = u_1 v

    Default bounds 0.5 1/m (``u1``) and 10 m/s^2 (``u2``).
    """

    name = "ct"
    input_names = ("curvature", "a")
    default_bounds = (0.5, 10.0)

    @classmethod
    @override
    def implied_inputs(cls, a: Tensor, b: Tensor, length: Tensor) -> Implied | None:
        """``yaw rate / v`` and the speed rate, where the vehicle moves."""
        curvature = yaw_rate(a, b) / mean_speed(a, b).clamp_min(MIN_SPEED)
        return curvature, speed_rate(a, b), moving(a, b)

    @override
    def turn_rate(self, v: Tensor, u1: Tensor) -> tuple[Entry, Entry]:
        return u1 * v, u1


class Unicycle(OrientationModel):
    r"""UC, unicycle: ``u1`` is the yaw rate [rad/s].

    .. math::
        \dot\psi = u_1

    Default bounds pi rad/s (``u1``) and 10 m/s^2 (``u2``).
    """

    name = "uc"
    input_names = ("yaw_rate", "a")
    default_bounds = (math.pi, 10.0)

    @classmethod
    def implied_inputs(cls, a: Tensor, b: Tensor, length: Tensor) -> Implied | None:
        """The yaw rate and the speed rate."""
        return yaw_rate(a, b), speed_rate(a, b), always(length)

    @override
    def turn_rate(self, v: Tensor, u1: Tensor) -> tuple[Entry, Entry]:
        return u1, 0.0


class SingleTrack(OrientationModel):
    r"""ST, kinematic single track (bicycle) model: ``u1`` is the front steering angle [rad].

    .. math::
        \beta = \arctan\Big(\frac{l_r}{l_f + l_r}\tan u_1\Big), \quad
        \dot x = v\cos(\psi + \beta), \quad \dot y = v\sin(\psi + \beta), \quad
        \dot\psi = \frac{v}{l_r}\sin\beta, \quad \dot v = u_2

    ``psi`` is the heading of the vehicle body; the velocity points along :math:`\psi + \beta`.
    Static parameters ``lf, lr`` [m]: distances from the centre of gravity to the front and rear axles,
    estimated from the length :math:`L` as :math:`l_f = l_r = 0.3\,\max(L, 1\,\mathrm{m})`. The
    wheelbase of road vehicles is close to 0.6 of their length (compact to large cars 0.60-0.62, vans
    about 0.6, bicycles about 0.6); the data give no axle loads, so the centre of gravity is put midway;
    the 1 m floor keeps :math:`1/l_r` finite for degenerate lengths (padding, pedestrians). Default bounds
    pi/4 rad (``u1``) and 10 m/s^2 (``u2``). At prediction time the slip angle is unknown (it depends on
    the first input), so :meth:`initial_state` takes the heading from the data's ``psi`` and ignores the
    slip; :meth:`kinematics` likewise reports the heading-aligned velocity ``v (cos psi, sin psi)``.
    """

    name = "st"
    input_names = ("steering", "a")
    default_bounds = (math.pi / 4, 10.0)
    static_names = ("lf", "lr")
    wheelbase_ratio: ClassVar[float] = 0.6
    min_length: ClassVar[float] = 1.0

    @override
    def static_params(self, length: Tensor, width: Tensor, kin: Tensor | None = None) -> Tensor:
        half = 0.5 * self.wheelbase_ratio * torch.clamp(length, min=self.min_length)
        return torch.stack([half, half], dim=-1)

    @classmethod
    def implied_inputs(cls, a: Tensor, b: Tensor, length: Tensor) -> Implied | None:
        r"""The steering angle and the speed rate, where the vehicle moves.

        The steering angle from :math:`\dot\psi = v \sin\beta / l_r`,
        :math:`\delta = \arctan(\tan\beta\,(l_f + l_r)/l_r)`.
        """
        lf = lr = 0.5 * cls.wheelbase_ratio * length.clamp_min(cls.min_length)
        v = mean_speed(a, b).clamp_min(MIN_SPEED)
        sin_beta = (yaw_rate(a, b) * lr / v).clamp(-0.999, 0.999)
        delta = torch.atan(torch.tan(torch.asin(sin_beta)) * (lf + lr) / lr)
        return delta, speed_rate(a, b), moving(a, b)

    @override
    def entries(
        self, state: Vector, u1: Tensor, u2: Tensor, static: tuple[Tensor, ...]
    ) -> tuple[Vector, Matrix]:
        psi, v = state.at(2), state.at(3)
        lf, lr = static
        beta = torch.atan(lr / (lf + lr) * torch.tan(u1))
        heading = psi + beta
        cos, sin = torch.cos(heading), torch.sin(heading)
        vc, vs = v * cos, v * sin
        dpsi_dv = torch.sin(beta) / lr
        f = Vector([vc, vs, v * dpsi_dv, u2])
        jac = Matrix([[0.0, 0.0, -vs, cos], [0.0, 0.0, vc, sin], [0.0, 0.0, 0.0, dpsi_dv], [0.0] * 4])
        return f, jac
