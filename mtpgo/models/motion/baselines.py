"""Baselines without learning (paper section VII): constant velocity and constant acceleration."""

from __future__ import annotations

import torch
from torch import Tensor

from mtpgo.models.motion.implied import Implied
from mtpgo.models.motion.integrators import DoubleIntegrator, TripleIntegrator

__all__ = ["ConstantAcceleration", "ConstantVelocity"]


class ConstantVelocity(DoubleIntegrator):
    """CV: the 2XI model with zero input; the inputs are ignored and bounded to 0.

    .. math::
        \\dot x = v_x, \\quad \\dot y = v_y, \\quad \\dot v_x = 0, \\quad \\dot v_y = 0

    Process noise (if a caller gives one) enters ``vx, vy``: a white-noise-acceleration model.
    """

    name = "cv"
    learnable = False
    default_bounds = (0.0, 0.0)
    offset_kinematics = None

    @classmethod
    def implied_inputs(cls, a: Tensor, b: Tensor, length: Tensor) -> Implied | None:
        """None: the inputs are ignored."""
        return None

    def _inputs(self, state: Tensor, u: Tensor) -> Tensor:
        return torch.zeros_like(u)


class ConstantAcceleration(TripleIntegrator):
    """CA: the 3XI model with zero input; the inputs are ignored and bounded to 0.

    .. math::
        \\dot x = v_x, \\ \\dot y = v_y, \\ \\dot v_x = a_x, \\ \\dot v_y = a_y, \\
        \\dot a_x = 0, \\ \\dot a_y = 0

    Process noise (if a caller gives one) enters ``ax, ay``: a white-noise-jerk model.
    """

    name = "ca"
    learnable = False
    default_bounds = (0.0, 0.0)

    @classmethod
    def implied_inputs(cls, a: Tensor, b: Tensor, length: Tensor) -> Implied | None:
        """None: the inputs are ignored."""
        return None

    def _inputs(self, state: Tensor, u: Tensor) -> Tensor:
        return torch.zeros_like(u)
