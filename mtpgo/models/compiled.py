"""Optional ``torch.compile`` of the hot tensor kernels (inductor; on CPU it needs a C++ compiler).

A few functions do most of the arithmetic on large intermediate tensors (the GATv2 attention logits over
every slot pair of the dense GAT+ path). Compiled, inductor fuses each into loops that never write those
intermediates to memory, forward and backward. :class:`Compiled` wraps such a function: the first call
compiles it (dynamic shapes, so batches of any size share one compilation; inductor caches the generated
code on disk, so later processes only re-trace), and the call runs eagerly instead when

- compilation is switched off: the environment variable ``MTPGO_COMPILE`` is ``0``, ``false``, ``no``
  or ``off`` (read at every call, so tests and tools can switch it);
- the caller is tracing (ONNX export, ``torch.jit.trace``) or already inside a compiled region;
- the first argument is small (``min_numel``);
- compiling failed once (no C++ compiler, an unsupported platform): logged once, eager from then on.

The compiled and the eager function compute the same formula; results agree to float32 rounding
(tests/models/test_compiled.py).
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable, Mapping
from typing import Any, Final, Generic, ParamSpec, TypeVar

import torch
from torch import Tensor

__all__ = ["COMPILE_ENV", "Compiled", "compile_enabled", "exporting", "kernels_apply", "small_matmul"]

logger = logging.getLogger(__name__)

COMPILE_ENV: Final[str] = "MTPGO_COMPILE"
_OFF: Final[frozenset[str]] = frozenset({"0", "false", "no", "off"})

# Variants one kernel may compile (grad modes, dtypes, input layouts, model instances), above
# dynamo's default of 8 past which it silently runs the rest eagerly.
_RECOMPILE_LIMIT: Final[int] = 64

P = ParamSpec("P")
R = TypeVar("R")


def compile_enabled() -> bool:
    """Whether :class:`Compiled` functions compile (``MTPGO_COMPILE`` is unset or not an off value)."""
    return os.environ.get(COMPILE_ENV, "1").strip().lower() not in _OFF


def small_matmul(a: Tensor, b: Tensor) -> Tensor:
    """``a @ b`` for batches of tiny matrices (the EKF's and the solver stages' (S, S) products).

    Inside a compiled region it is a broadcast multiply-and-sum, which inductor fuses into its loops:
    an extern batched GEMM runs one tiny product at a time (three (9200, 5, 5) products in
    one compiled function: 5.3 -> 2.0 ms). Elsewhere (eager, tracing, ONNX export) it is the plain product.
    """
    if torch.compiler.is_compiling():
        return (a.unsqueeze(-1) * b.unsqueeze(-3)).sum(-2)
    return a @ b


def exporting() -> bool:
    """Whether the caller is being traced for export (``torch.jit.trace``, the ONNX exporter)."""
    # torch.jit.is_tracing is public but unannotated and not in torch.jit.__all__
    tracing = torch.jit.is_tracing()  # type: ignore[attr-defined, no-untyped-call]
    return bool(tracing or torch.onnx.is_in_onnx_export())


def kernels_apply() -> bool:
    """Whether the hand-written kernels (C++ attention, oneDNN products) replace the tensor formulas.

    Inside a compiled region, or eagerly with compilation on; never while tracing for export (the
    ONNX graphs keep the formulas) nor with ``MTPGO_COMPILE`` off (the test suite, the service's default).
    """
    return torch.compiler.is_compiling() or (compile_enabled() and not exporting())


def _tracing() -> bool:
    return exporting() or torch.compiler.is_compiling()


class Compiled(Generic[P, R]):
    """``fn`` compiled on first use with ``torch.compile(dynamic=True)``, eager where that cannot apply.

    Args:
        fn: a function of tensors without side effects (Python scalars are best closed over: an argument
            becomes a 0-d tensor input converted on every call).
        min_numel: calls whose first argument has fewer elements run eagerly: a compiled call costs
            tens of microseconds of guard checks, more than a few eager ops on one scene's tensors.
        options: inductor options of the compilation (``torch.compile``'s ``options``).
    """

    def __init__(
        self, fn: Callable[P, R], min_numel: int = 0, options: Mapping[str, str | int | bool] | None = None
    ) -> None:
        self.fn = fn
        self.min_numel = min_numel
        self.options: dict[str, str | int | bool | Callable[..., Any]] | None = (
            dict(options) if options else None
        )
        self._compiled: Callable[P, R] | None = None
        self._failed = False
        self._lock = threading.Lock()

    def __call__(self, *args: P.args, **kwargs: P.kwargs) -> R:
        """``fn(*args, **kwargs)``: compiled, or eager where compiling cannot apply or failed."""
        first = args[0] if args else None
        small = isinstance(first, torch.Tensor) and first.numel() < self.min_numel
        if small or self._failed or not compile_enabled() or _tracing():
            return self.fn(*args, **kwargs)
        with self._lock:
            if self._compiled is None:
                self._compiled = torch.compile(self.fn, dynamic=True, options=self.options)
        try:
            with torch._dynamo.config.patch(recompile_limit=_RECOMPILE_LIMIT):
                return self._compiled(*args, **kwargs)
        except Exception as exc:  # inductor raises many types (compiler missing, unsupported op, ...)
            out = self.fn(*args, **kwargs)  # a genuine error of the inputs raises again here
            self._failed = True
            logger.warning(
                "torch.compile of %s failed, running it eagerly from now on (%s: %s)",
                getattr(self.fn, "__qualname__", self.fn),
                type(exc).__name__,
                exc,
            )
            return out
