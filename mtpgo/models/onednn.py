"""The network's linear layers with their matrix products on oneDNN, where the compiled kernels apply.

torch's CPU matrix product calls MKL, which runs its generic AVX2 kernels on processors other than
Intel's (the AMD EPYC of this project's machines among them); oneDNN, which torch ships as
``mkldnn``, picks its kernels by instruction set: a (1200, 64) x (64, 192) product, one thread,
86 -> 184 GFLOP/s (docs/speed.md). A oneDNN call costs about 20 us against MKL's 3 us, so only products
of at least :data:`MIN_ROWS` rows take it.

:class:`Linear` is ``nn.Linear`` (same parameters and checkpoints) whose product is :func:`mm_nt`, an op
with its autograd formula (both gradients are oneDNN products too) and its shapes for ``torch.compile``
(in C++ where :mod:`mtpgo.models.native` builds its extension, else in Python), where compilation is on
(``MTPGO_COMPILE``), for float32 on CPU, when torch has oneDNN, and not while tracing: exported graphs
and the test suite keep ``F.linear``.
"""

from __future__ import annotations

from typing import Any, Final

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from typing_extensions import override

from mtpgo.models import native
from mtpgo.models.compiled import kernels_apply

__all__ = ["MIN_ROWS", "Linear", "available", "linear", "mm_nt"]

MIN_ROWS: Final[int] = 256  # below, MKL's cheaper call wins (one scene: 9 agents, 8 components)


# read once: dynamo does not trace torch.backends.mkldnn.is_available (a graph break per call)
_AVAILABLE: Final[bool] = torch.backends.mkldnn.is_available() and hasattr(
    torch.ops.mkldnn, "_linear_pointwise"
)


def available() -> bool:
    """Whether this torch has oneDNN's linear op on CPU."""
    return _AVAILABLE


def _plain(t: Tensor) -> Tensor:
    """``t`` if it is row- or column-major, else a row-major copy (oneDNN is slow on other strides)."""
    rows, cols = t.shape
    if t.stride() in ((cols, 1), (1, rows)):
        return t
    return t.contiguous()


@torch.library.custom_op("mtpgo::mm_nt", mutates_args=())
def _mm_nt_python(a: Tensor, b: Tensor) -> Tensor:
    """:func:`mm_nt` where the C++ extension is not built: oneDNN copies a column-major ``a`` itself."""
    out: Tensor = torch.ops.mkldnn._linear_pointwise(_plain(a), _plain(b), None, "none", [], "")
    return out


@_mm_nt_python.register_fake
def _(a: Tensor, b: Tensor) -> Tensor:
    return a.new_empty((a.shape[0], b.shape[0]))


def mm_nt(a: Tensor, b: Tensor) -> Tensor:
    """``a @ b.T`` of a (M, K) and b (N, K), float32 on CPU, by oneDNN: (M, N).

    The C++ op (``onednn.cpp``: no Python per call, a column-major ``a`` transposed by SIMD tiles)
    where :mod:`mtpgo.models.native`'s extension is built, else the Python op.
    """
    if native.attend_op() is not None:
        out: Tensor = torch.ops.mtpgo.mm_nt_onednn.default(a, b)
        return out
    fallback: Tensor = _mm_nt_python(a, b)
    return fallback


def _setup_context(ctx: Any, inputs: tuple[Tensor, Tensor], output: Tensor) -> None:  # noqa: ARG001
    ctx.save_for_backward(*inputs)


def _backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, Tensor | None]:
    a, b = ctx.saved_tensors
    grad_a = mm_nt(grad, b.t()) if ctx.needs_input_grad[0] else None
    grad_b = _weight_grad(grad, a) if ctx.needs_input_grad[1] else None
    return grad_a, grad_b


def _weight_grad(grad: Tensor, a: Tensor) -> Tensor:
    """``grad.T @ a`` of a (M, N) and a (M, K): (N, K).

    The first operand is copied to row-major, which a transposed (M, x) operand is not; the product
    is taken in whichever order copies the narrower of the two (a transposed copy of a (1200, 192)
    gradient took 125 us, as long as the product itself, before the C++ transpose).
    """
    if a.shape[1] < grad.shape[1]:
        product: Tensor = mm_nt(a.t(), grad.t())
        return product.t()
    out: Tensor = mm_nt(grad.t(), a.t())
    return out


_mm_nt_python.register_autograd(_backward, setup_context=_setup_context)


def register_native() -> None:
    """Shapes and the autograd formula of the C++ op (:mod:`mtpgo.models.native` calls it on loading)."""

    @torch.library.register_fake("mtpgo::mm_nt_onednn")  # type: ignore[untyped-decorator]
    def _native_fake(a: Tensor, b: Tensor) -> Tensor:
        return a.new_empty((a.shape[0], b.shape[0]))

    torch.library.register_autograd("mtpgo::mm_nt_onednn", _backward, setup_context=_setup_context)


def _applies(x: Tensor, weight: Tensor) -> bool:
    if x.dtype != torch.float32 or weight.dtype != torch.float32 or x.device.type != "cpu":
        return False
    return x.numel() >= MIN_ROWS * x.shape[-1] and available() and kernels_apply()


def linear(x: Tensor, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    """``F.linear(x, weight, bias)``, the product on oneDNN where that applies (see the module)."""
    if not _applies(x, weight):
        return F.linear(x, weight, bias)
    product: Tensor = mm_nt(x.reshape(-1, x.shape[-1]), weight)
    out = product.view(*x.shape[:-1], weight.shape[0])
    return out if bias is None else out + bias


class Linear(nn.Linear):
    """``nn.Linear`` computed by :func:`linear`."""

    @override
    def forward(self, x: Tensor) -> Tensor:
        return linear(x, self.weight, self.bias)
