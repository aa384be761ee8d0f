r"""Input bounds of the motion models from training-data statistics.

Each motion model's inputs :math:`u = (u_1, u_2)` are clamped to :math:`|u_i| \le b_i` (HardTanh). The
bounds are set from the inputs that the ground-truth trajectories of the training split *imply* for
that model: for every agent and pair of consecutive observed future steps (0.2 s apart) the implied
input is computed from the recorded kinematics, and

.. math::
    b_i = \text{margin} \cdot Q_p\big(|u_i|\big)

with :math:`Q_p` the ``percentile``-th percentile (default 99.5) over all such samples and a margin of
1.1, floored at 1 % of the model's default bound. What a model's inputs imply is its own classmethod
:meth:`~mtpgo.models.motion.MotionModel.implied_inputs` (1XI: the velocity, UC: the yaw rate and the
speed rate, ST: the steering angle, ...); models without one (the neural ODEs' latent inputs, the
baselines without inputs) keep their default bounds.
"""

from __future__ import annotations

from typing import Final

import numpy as np
from torch import Tensor

from mtpgo.data.dataset import SceneDataset
from mtpgo.models.motion import motion_model_class

__all__ = ["DEFAULT_PERCENTILE", "MARGIN", "implied_inputs", "input_bounds"]

DEFAULT_PERCENTILE: Final[float] = 99.5
MARGIN: Final[float] = 1.1


def implied_inputs(dataset: SceneDataset, motion: str) -> tuple[Tensor, Tensor] | None:
    """The inputs of ``motion`` implied by the ground-truth futures of every agent of ``dataset``.

    Returns:
        ``(u1, u2)`` 1-d tensors of samples (each filtered by its own validity), or ``None`` for a model
        without a physical estimator (neural ODEs, baselines).

    Raises:
        ValueError: unknown motion model (lists the valid ones).
    """
    cls = motion_model_class(motion)
    y, mask = dataset.tensors["y"], dataset.tensors["fut_mask"]  # (N, H, 7), (N, H)
    both = mask[:, :-1] & mask[:, 1:]  # (N, H - 1)
    agent, step = both.nonzero(as_tuple=True)
    a, b = y[agent, step].double(), y[agent, step + 1].double()
    length = dataset.tensors["length"][agent].double()
    implied = cls.implied_inputs(a, b, length)
    if implied is None:
        return None
    u1, u2, valid = implied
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
    default = motion_model_class(motion).default_bounds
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
