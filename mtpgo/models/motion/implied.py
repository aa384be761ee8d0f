r"""What the motion models' ``implied_inputs`` classmethods share: kinematics of consecutive steps.

A motion model's :meth:`~mtpgo.models.motion.MotionModel.implied_inputs` maps the recorded kinematics
``a``, ``b`` (P, 7) of two consecutive observed steps ``DT`` apart (``mtpgo.scene.KINEMATICS`` order)
and the agents' lengths (P,) to the inputs ``(u1, u2, valid)`` that would have driven the model from
``a`` to ``b``; ``mtpgo.training.bounds`` sets the input bounds from their percentiles.
"""

from __future__ import annotations

from typing import Final

import torch
from torch import Tensor

from mtpgo.scene import DT, KINEMATICS

__all__ = ["MIN_SPEED", "Implied", "always", "mean_speed", "moving", "speed", "speed_rate", "yaw_rate"]

# (u1, u2, valid): the implied inputs and which samples define them, each (P,)
Implied = tuple[Tensor, Tensor, Tensor]

MIN_SPEED: Final[float] = 1.0  # [m/s] below which a heading (and so a curvature or steering) is undefined
VX, VY, AX, AY, PSI = (KINEMATICS.index(k) for k in ("vx", "vy", "ax", "ay", "psi"))


def speed(kin: Tensor) -> Tensor:
    r""":math:`\|(v_x, v_y)\|` (P,)."""
    return torch.hypot(kin[:, VX], kin[:, VY])


def mean_speed(a: Tensor, b: Tensor) -> Tensor:
    """The mean speed over the step (P,)."""
    return 0.5 * (speed(a) + speed(b))


def yaw_rate(a: Tensor, b: Tensor) -> Tensor:
    """The wrapped yaw difference over ``DT`` [rad/s] (P,)."""
    d = b[:, PSI] - a[:, PSI]
    return torch.atan2(torch.sin(d), torch.cos(d)) / DT


def speed_rate(a: Tensor, b: Tensor) -> Tensor:
    """The speed difference over ``DT`` [m/s^2] (P,)."""
    return (speed(b) - speed(a)) / DT


def moving(a: Tensor, b: Tensor) -> Tensor:
    """Samples faster than ``MIN_SPEED`` at both ends (P,) bool."""
    return torch.minimum(speed(a), speed(b)) > MIN_SPEED


def always(length: Tensor) -> Tensor:
    """Every sample valid (P,) bool."""
    return torch.ones_like(length, dtype=torch.bool)
