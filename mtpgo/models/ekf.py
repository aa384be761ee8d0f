r"""Extended Kalman filter time update (paper section VI-C).

.. math::
    \hat x_{k+1} = \Phi_h(\hat x_k, u_k), \qquad
    P_{k+1} = F_k P_k F_k^\top + G Q_k G^\top, \qquad
    Q_k = \begin{pmatrix} \sigma_1^2 & \rho\sigma_1\sigma_2 \\
                           \rho\sigma_1\sigma_2 & \sigma_2^2 \end{pmatrix}

:math:`\Phi_h` is one solver step, :math:`F_k` the Jacobian of that step (see
:mod:`mtpgo.models.solvers`) and :math:`G = \Delta t\,E` puts the input noise on the states the
inputs drive (:meth:`mtpgo.models.motion.MotionModel.noise_gain`). The initial covariance
:math:`P_0 = 10^{-5} I` is the caller's choice.

The closed-form path (:func:`time_update`, :func:`process_noise_term`, :func:`process_noise`) is plain
tensor operations (ONNX-exportable); :func:`reference_jacobian` is the automatic-differentiation
reference used by tests and benchmarks only.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor

from mtpgo.models.compiled import Compiled, small_matmul

__all__ = ["covariance_update", "process_noise", "process_noise_term", "reference_jacobian", "time_update"]

OneStep = Callable[[Tensor, Tensor, Tensor], Tensor]


def process_noise(sigma: Tensor, rho: Tensor) -> Tensor:
    r"""Input-noise covariance from standard deviations and correlation.

    Args:
        sigma: standard deviations :math:`(\sigma_1, \sigma_2) > 0`, shape (..., 2), in the inputs' units.
        rho: correlation in (-1, 1), shape (...,).

    Returns:
        :math:`Q`, shape (..., 2, 2), symmetric positive definite for :math:`|\rho| < 1`.
    """
    s1, s2 = sigma[..., 0], sigma[..., 1]
    off = rho * s1 * s2
    return torch.stack([s1 * s1, off, off, s2 * s2], dim=-1).reshape(*off.shape, 2, 2)


def process_noise_term(gain: Tensor, q: Tensor) -> Tensor:
    r""":math:`G Q G^\top`: gain (S, 2), q (..., 2, 2) symmetric -> (..., S, S).

    Computed as :math:`(Q G^\top)^\top G^\top` (equal for a symmetric ``Q``): only right-multiplications
    by the constant matrix, which fold the batch into one matrix product (a broadcast left
    multiplication runs one tiny product per batch element, in torch and ONNX Runtime alike).
    """
    gt = gain.transpose(-1, -2)
    return small_matmul(small_matmul(q, gt).transpose(-1, -2), gt)


def time_update(cov: Tensor, transition: Tensor, noise: Tensor) -> Tensor:
    r""":math:`P' = F P F^\top + N`, symmetrised against rounding.

    Args:
        cov: :math:`P`, shape (..., S, S).
        transition: :math:`F`, broadcastable to (..., S, S) (a constant (S, S) matrix works).
        noise: :math:`N = G Q G^\top`, broadcastable to (..., S, S).

    Returns:
        :math:`P'`, shape (..., S, S), exactly symmetric.
    """
    ft = transition.transpose(-1, -2)
    if transition.dim() == 2 and not torch.compiler.is_compiling():
        # constant F (linear models): right-multiplications fold the batch into one matrix product,
        # much faster than a batched product of tiny matrices; F P^T F^T symmetrises to F P F^T below.
        # Compiled, small_matmul's fused multiply-and-sums serve either F.
        spread = (cov @ ft).transpose(-1, -2).contiguous() @ ft
    else:
        spread = small_matmul(small_matmul(transition, cov), ft)
    out = spread + noise
    return 0.5 * (out + out.transpose(-1, -2))


def _covariance_update(cov: Tensor, transition: Tensor, gain: Tensor, q: Tensor) -> Tensor:
    return time_update(cov, transition, process_noise_term(gain, q))


_compiled_update = Compiled(_covariance_update, min_numel=8192)  # cov of ~64 agents, 8 components


def covariance_update(cov: Tensor, transition: Tensor, gain: Tensor, q: Tensor) -> Tensor:
    """:func:`time_update` with the noise :func:`process_noise_term` of ``gain`` and ``q``, compiled.

    Compiled into a few fused loops where :mod:`mtpgo.models.compiled` applies (the products of tiny
    (S, S) matrices are otherwise dozens of batched calls per step).
    """
    if torch.compiler.is_compiling():  # inside a compiled region
        return _covariance_update(cov, transition, gain, q)
    # contiguous: the first step's covariance is an expanded identity, a layout of its own to compile
    return _compiled_update(cov.contiguous(), transition.contiguous(), gain, q.contiguous())


def reference_jacobian(
    one_step: OneStep, state: Tensor, u: Tensor, static: Tensor, batched: bool = True
) -> Tensor:
    r"""Jacobian of a one-step map by automatic differentiation (the reference path).

    Args:
        one_step: ``(state (S,) or (B, S), u, static) -> next state``, written for any leading dims.
        state: (..., S).
        u: (..., 2), broadcastable against ``state``.
        static: (..., P), broadcastable.
        batched: True: ``torch.func.vmap(jacrev(one_step))`` over the flattened samples (needs a step
            without data-dependent control flow). False: ``torch.autograd.functional.jacobian`` of the
            batch sum, for torchdiffeq steps (their autograd.Function does not support ``torch.func``;
            adaptive samples share one step-size sequence there, as in the forward pass).

    Returns:
        :math:`\partial x_{k+1} / \partial x_k`, shape (..., S, S).
    """
    n = state.shape[-1]
    lead = torch.broadcast_shapes(state.shape[:-1], u.shape[:-1], static.shape[:-1])
    batch = math.prod(lead)
    s = state.expand(*lead, n).reshape(batch, n)
    uu = u.expand(*lead, u.shape[-1]).reshape(batch, u.shape[-1])
    p = static.expand(*lead, static.shape[-1]).reshape(batch, static.shape[-1])
    if batched:
        jac: Tensor = torch.func.vmap(torch.func.jacrev(one_step, argnums=0))(s, uu, p)
    else:
        # torchdiffeq's custom autograd.Function does not support torch.func transforms
        summed: Tensor = torch.autograd.functional.jacobian(
            lambda x: one_step(x, uu, p).sum(0), s, create_graph=True
        )
        jac = summed.permute(1, 0, 2)
    return jac.reshape(*lead, n, n)
