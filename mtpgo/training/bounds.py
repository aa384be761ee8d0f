r"""Input bounds of the motion models from training-data statistics.

Each motion model's inputs :math:`u = (u_1, u_2)` are clamped to :math:`|u_i| \le b_i` (HardTanh). The
bounds are set from the inputs that the ground-truth trajectories of the training split *imply* for
that model: for every agent and pair of consecutive observed future steps (0.2 s apart) the implied
input is computed from the recorded kinematics, and

.. math::
    b_i = \text{margin} \cdot Q_p\big(|u_i|\big)

with :math:`Q_p` the ``percentile``-th percentile (default 99.5) over all such samples and a margin of
1.1, floored at 1 % of the model's default bound. The implied inputs are:

==========  =====================================  ============================================
model       :math:`u_1`                            :math:`u_2`
==========  =====================================  ============================================
``1xi``     :math:`v_x` [m/s]                      :math:`v_y` [m/s]
``2xi``     :math:`a_x` [m/s^2]                    :math:`a_y` [m/s^2]
``3xi``     :math:`\Delta a_x / \Delta t` [m/s^3]  :math:`\Delta a_y / \Delta t`
``cl``      :math:`v\,\dot\psi` [m/s^2]            :math:`\Delta v / \Delta t` [m/s^2]
``ct``      :math:`\dot\psi / v` [1/m]             :math:`\Delta v / \Delta t`
``uc``      :math:`\dot\psi` [rad/s]               :math:`\Delta v / \Delta t`
``st``      steering :math:`\delta` [rad]          :math:`\Delta v / \Delta t`
==========  =====================================  ============================================

with :math:`v = \|(v_x, v_y)\|`, :math:`\dot\psi` the wrapped yaw difference over :math:`\Delta t`, and
the single-track steering from :math:`\dot\psi = v \sin\beta / l_r`,
:math:`\delta = \arctan(\tan\beta\,(l_f + l_r)/l_r)` with :math:`l_f = l_r` as in
:class:`~mtpgo.models.motion.SingleTrack`. The curvature-type inputs (``cl``, ``ct``, ``st``) use only
samples with :math:`v > 1` m/s, where the heading is defined. The neural ODEs' inputs have no physical
meaning and the baselines have none, so those keep the model's default bounds.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Final

import numpy as np
import torch
from torch import Tensor

from mtpgo.data.dataset import SceneDataset
from mtpgo.models.motion import MOTION_MODELS
from mtpgo.scene import DT, KINEMATICS

__all__ = ["BOUND_ESTIMATORS", "DEFAULT_PERCENTILE", "MARGIN", "implied_inputs", "input_bounds"]

DEFAULT_PERCENTILE: Final[float] = 99.5
MARGIN: Final[float] = 1.1
_MIN_SPEED: Final[float] = 1.0  # [m/s]
_VX, _VY, _AX, _AY, _PSI = (KINEMATICS.index(k) for k in ("vx", "vy", "ax", "ay", "psi"))

# (kin_k, kin_{k+1}, length) -> (u1, u2, valid) for consecutive observed steps, shapes (P, 7), (P,).
Estimator = Callable[[Tensor, Tensor, Tensor], tuple[Tensor, Tensor, Tensor]]


def _speed(kin: Tensor) -> Tensor:
    return torch.hypot(kin[:, _VX], kin[:, _VY])


def _yaw_rate(a: Tensor, b: Tensor) -> Tensor:
    d = b[:, _PSI] - a[:, _PSI]
    return torch.atan2(torch.sin(d), torch.cos(d)) / DT


def _dv(a: Tensor, b: Tensor) -> Tensor:
    return (_speed(b) - _speed(a)) / DT


def _moving(a: Tensor, b: Tensor) -> Tensor:
    return torch.minimum(_speed(a), _speed(b)) > _MIN_SPEED


def _velocity(a: Tensor, b: Tensor, length: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    return b[:, _VX], b[:, _VY], torch.ones_like(length, dtype=torch.bool)


def _acceleration(a: Tensor, b: Tensor, length: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    return b[:, _AX], b[:, _AY], torch.ones_like(length, dtype=torch.bool)


def _jerk(a: Tensor, b: Tensor, length: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    return (
        (b[:, _AX] - a[:, _AX]) / DT,
        (b[:, _AY] - a[:, _AY]) / DT,
        torch.ones_like(length, dtype=torch.bool),
    )


def _curvilinear(a: Tensor, b: Tensor, length: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    v = 0.5 * (_speed(a) + _speed(b))
    return v * _yaw_rate(a, b), _dv(a, b), _moving(a, b)


def _curvature(a: Tensor, b: Tensor, length: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    v = 0.5 * (_speed(a) + _speed(b))
    return _yaw_rate(a, b) / v.clamp_min(_MIN_SPEED), _dv(a, b), _moving(a, b)


def _unicycle(a: Tensor, b: Tensor, length: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    return _yaw_rate(a, b), _dv(a, b), torch.ones_like(length, dtype=torch.bool)


def _steering(a: Tensor, b: Tensor, length: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    st = MOTION_MODELS["st"]
    lf = lr = 0.5 * float(getattr(st, "wheelbase_ratio", 0.6)) * length.clamp_min(1.0)
    v = (0.5 * (_speed(a) + _speed(b))).clamp_min(_MIN_SPEED)
    sin_beta = (_yaw_rate(a, b) * lr / v).clamp(-0.999, 0.999)
    delta = torch.atan(torch.tan(torch.asin(sin_beta)) * (lf + lr) / lr)
    return delta, _dv(a, b), _moving(a, b)


BOUND_ESTIMATORS: Final[dict[str, Estimator | None]] = {
    "1xi": _velocity,
    "2xi": _acceleration,
    "3xi": _jerk,
    "cl": _curvilinear,
    "ct": _curvature,
    "uc": _unicycle,
    "st": _steering,
    "node1": None,  # latent inputs: default bounds
    "node2": None,
    "cv": None,  # baselines: no inputs
    "ca": None,
    "ctrv": None,
    "ctra": None,
}


def implied_inputs(dataset: SceneDataset, motion: str) -> tuple[Tensor, Tensor] | None:
    """The inputs of ``motion`` implied by the ground-truth futures of every agent of ``dataset``.

    Returns:
        ``(u1, u2)`` 1-d tensors of samples (each filtered by its own validity), or ``None`` for a model
        without a physical estimator (neural ODEs, baselines).

    Raises:
        ValueError: unknown motion model (lists the valid ones).
    """
    if motion not in BOUND_ESTIMATORS:
        raise ValueError(f"unknown motion model {motion!r}; valid: {', '.join(BOUND_ESTIMATORS)}")
    estimator = BOUND_ESTIMATORS[motion]
    if estimator is None:
        return None
    y, mask = dataset.tensors["y"], dataset.tensors["fut_mask"]  # (N, H, 7), (N, H)
    both = mask[:, :-1] & mask[:, 1:]  # (N, H - 1)
    agent, step = both.nonzero(as_tuple=True)
    a, b = y[agent, step].double(), y[agent, step + 1].double()
    length = dataset.tensors["length"][agent].double()
    u1, u2, valid = estimator(a, b, length)
    return u1[valid], u2[valid]


def input_bounds(
    dataset: SceneDataset, motion: str, percentile: float = DEFAULT_PERCENTILE
) -> tuple[float, float]:
    """Symmetric input bounds ``(b1, b2)`` of ``motion`` from ``dataset`` (see the module docstring).

    Args:
        dataset: the training split.
        motion: motion-model name.
        percentile: percentile of ``|u_i|`` in (0, 100].

    Raises:
        ValueError: unknown motion model or percentile out of range.
    """
    if not 0.0 < percentile <= 100.0:
        raise ValueError(f"percentile must lie in (0, 100], got {percentile}")
    default = MOTION_MODELS[motion].default_bounds if motion in MOTION_MODELS else (0.0, 0.0)
    samples = implied_inputs(dataset, motion)
    if samples is None:
        return float(default[0]), float(default[1])
    out = []
    for u, d in zip(samples, default, strict=True):
        if u.numel() == 0:
            out.append(float(d))
            continue
        q = float(np.percentile(u.abs().numpy(), percentile))
        out.append(max(MARGIN * q, 0.01 * float(d)))
    return out[0], out[1]
