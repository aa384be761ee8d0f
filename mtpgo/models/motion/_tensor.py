"""Small nan-free tensor helpers shared by the motion models (all ONNX-exportable)."""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["safe_atan2", "safe_hypot", "wrap_angle"]

_TINY = 1e-12  # squared speed [m^2/s^2] below which a direction is undefined


def safe_atan2(y: Tensor, x: Tensor) -> Tensor:
    """``atan2(y, x)`` that is 0, with zero gradient, where ``x^2 + y^2`` is below 1e-12."""
    small = x * x + y * y < _TINY
    return torch.where(
        small, torch.zeros_like(x), torch.atan2(torch.where(small, 0.0, y), torch.where(small, 1.0, x))
    )


def safe_hypot(x: Tensor, y: Tensor) -> Tensor:
    """``sqrt(x^2 + y^2)`` with a finite (zero) gradient at the origin."""
    r2 = x * x + y * y
    small = r2 < _TINY
    return torch.where(small, torch.zeros_like(r2), torch.sqrt(torch.where(small, 1.0, r2)))


def wrap_angle(angle: Tensor) -> Tensor:
    """Wrap to (-pi, pi] smoothly: ``atan2(sin a, cos a)``."""
    return torch.atan2(torch.sin(angle), torch.cos(angle))
