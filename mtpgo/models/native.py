"""The GATv2 attention of the dense GAT+ layers and the NODE fields as C++ kernels, built on first use.

Inside a compiled training step, inductor's backward of the attention logits wrote the
(S, A, A, heads, C) gradient of the pre-activation to memory and read it back once per reduction:
about 10 ms of a 2XI decoder step of 128 scenes (both GNNs), the largest kernel of the step; the
masked softmax and the aggregation (a batched product of (A, A) by (A, C) matrices, one tiny product
per scene) were a dozen more small kernels. ``gatv2.cpp`` computes the logits, the softmax and the
aggregation of one scene at a time in cache, and its backward recomputes each pair's pre-activation
and accumulates all gradients in one pass over the scene's pairs.

The NODE1/NODE2 fields (``fields.cpp``, :func:`field_op`): inside a compiled training step each
evaluation of a field's MLP (value and gradient, 3 -> 16 -> 16 -> 1) was about ten matrix products of
(N M, 16) operands and as many elementwise kernels, forward and backward; the kernel computes a
block of rows at a time with each hidden unit one SIMD vector over the rows.

``onednn.cpp`` is :func:`mtpgo.models.onednn.mm_nt`'s product without Python per call, its first
operand transposed in 16 x 16 blocks through SIMD registers where it is column-major.

The ops ``torch.ops.mtpgo.gatv2_attend``, ``mtpgo.mlp_field`` and their backward ops are registered
with PyTorch's dispatcher together with their shapes (a fake implementation) and the autograd formula,
so they run eagerly and inside ``torch.compile``'d regions (inductor calls them as extern kernels).
:func:`attend_op` builds the extension with ``torch.utils.cpp_extension`` (a C++ compiler and ninja)
into torch's extension folder (``TORCH_EXTENSIONS_DIR``; by default under the user's cache), once per
source, CPU instruction set, torch and Python version (about 40 s; from copies of the sources in that
folder, so that every checkout shares one build), and loads it; where that fails it logs once and
returns ``None``, and the GAT+ layers and the fields keep their tensor formulas. Builders take turns
under an ``flock`` (released by the system when a process dies), so the lock file that a killed build
leaves behind, on which torch would wait forever, is removed.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import shutil
import sys
import threading
from collections.abc import Callable, Iterator
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any, Final

import torch
from torch import Tensor

__all__ = ["AttendOp", "FieldOp", "attend_op", "build_directory", "field_op"]

logger = logging.getLogger(__name__)

# one extension: the attention (gatv2.cpp), the NODE fields (fields.cpp), the oneDNN product (onednn.cpp)
_SOURCES: Final[tuple[str, ...]] = ("gatv2.cpp", "fields.cpp", "onednn.cpp")
# compiler flags per instruction set torch dispatches to (the attention's loops are vectorised over C;
# the fields use at::vec, whose implementation the CPU_CAPABILITY macro picks, as in torch's kernels)
_ISA_FLAGS: Final[dict[str, list[str]]] = {
    "AVX512": ["-mavx512f", "-mavx512vl", "-mavx512bw", "-mavx512dq", "-mfma", "-DCPU_CAPABILITY_AVX512"],
    "AVX2": ["-mavx2", "-mfma", "-DCPU_CAPABILITY_AVX2"],
}

# (x_l, x_r, weight, mask, w_edge, att, negative_slope) -> (S, A, C), as GATPlus.forward's attention
AttendOp = Callable[[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, float], Tensor]


# (z, w1, b1, w2, b2, w3, c, wrt) -> value (R,), gradient (R, wrt): ScalarMLP.value_and_grad of an MLP
# with two hidden layers (weights w1, w2 and biases b1, b2; the output layer's weight w3 and bias c)
FieldOp = Callable[[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, int], tuple[Tensor, Tensor]]


class _State:
    op: AttendOp | None = None
    failed: bool = False
    lock = threading.Lock()


def attend_op() -> AttendOp | None:
    """The attention of a GAT+ layer: the kernel, built and loaded on the first call; ``None`` if that failed.

    Inside a compiled region it only reports what was loaded before (no build while dynamo traces).
    """
    if _State.op is not None or _State.failed or torch.compiler.is_compiling():
        return _State.op
    with _State.lock:
        if _State.op is None and not _State.failed:
            try:
                _load()
            except Exception as exc:  # compiler or ninja missing, a build error: keep the formulas
                _State.failed = True
                logger.warning("the GATv2 C++ kernel could not be built; using the tensor formulas (%s: %s)",
                               type(exc).__name__, exc)  # fmt: skip
    return _State.op


def field_op() -> FieldOp | None:
    """The NODE fields' kernel, loaded with the attention's (:func:`attend_op`); ``None`` if that failed."""
    return _field if attend_op() is not None else None


def build_directory() -> tuple[Path, list[str]]:
    """The extension's build folder in torch's extension folder, and its compiler flags.

    One folder per source, flags, torch and Python version (the name holds their digest).
    """
    from torch.utils import cpp_extension

    isa = torch.backends.cpu.get_cpu_capability()
    flags = ["-O3", "-fopenmp-simd", "-ffp-contract=fast", *_ISA_FLAGS.get(isa, [])]
    key = [
        *(source.read_bytes() for source in _sources()),
        " ".join(flags).encode(),
        torch.__version__.encode(),
    ]
    digest = hashlib.sha256(b"\0".join([*key, sys.version.encode()])).hexdigest()
    root = os.environ.get("TORCH_EXTENSIONS_DIR") or cpp_extension.get_default_build_root()
    return Path(root) / f"mtpgo_native_{isa.lower()}_{digest[:12]}", flags


def _sources() -> list[Traversable]:
    return [resources.files("mtpgo.models").joinpath(name) for name in _SOURCES]


def _load() -> None:
    from torch.utils import cpp_extension

    build, flags = build_directory()
    if shutil.which("ninja") is None:  # the ninja wheel's binary, when the venv is not on PATH
        import ninja

        os.environ["PATH"] = ninja.BIN_DIR + os.pathsep + os.environ.get("PATH", "")
    build.mkdir(parents=True, exist_ok=True)
    with _exclusive(build / "mtpgo.lock"):
        # torch's own lock file is left behind by a build that was killed, and torch then waits for it
        # forever; every build holds the lock above, so holding it means that file is stale
        (build / "lock").unlink(missing_ok=True)
        cpp_extension.load(
            name=build.name,
            sources=[str(path) for path in _copied_sources(build / "src")],
            extra_cflags=flags,
            build_directory=str(build),
            is_python_module=False,
        )
    _register()
    _State.op = _attend


def _copied_sources(folder: Path) -> list[Path]:
    """The sources copied into ``folder`` (rewritten only where they differ).

    torch's build file names its sources by path: built from each checkout's own files, two checkouts
    (a git worktree, an installed copy) rebuilt the shared folder for each other (~2 min each time).
    """
    folder.mkdir(exist_ok=True)
    paths = []
    for source in _sources():
        path, text = folder / source.name, source.read_bytes()
        if not path.is_file() or path.read_bytes() != text:
            path.write_bytes(text)
        paths.append(path)
    return paths


@contextlib.contextmanager
def _exclusive(path: Path) -> Iterator[None]:
    """An exclusive ``flock`` on ``path`` (POSIX): the system releases it when its process ends."""
    import fcntl

    with path.open("a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _attend(
    x_l: Tensor, x_r: Tensor, weight: Tensor, mask: Tensor, w_edge: Tensor, att: Tensor, slope: float
) -> Tensor:
    out: Tensor = torch.ops.mtpgo.gatv2_attend.default(x_l, x_r, weight, mask, w_edge, att, slope)[0]
    return out


def _field(
    z: Tensor, w1: Tensor, b1: Tensor, w2: Tensor, b2: Tensor, w3: Tensor, c: Tensor, wrt: int
) -> tuple[Tensor, Tensor]:
    value, grad = torch.ops.mtpgo.mlp_field.default(z, w1, b1, w2, b2, w3, c, wrt)
    return value, grad


def _register() -> None:
    """Shapes and the autograd formulas of the ops."""
    from mtpgo.models import onednn

    _register_attention()
    _register_field()
    onednn.register_native()

    @torch.library.register_fake("mtpgo::transposed")  # type: ignore[untyped-decorator]
    def _transposed_fake(x: Tensor) -> Tensor:
        return x.new_empty(x.shape[1], x.shape[0])


def _register_field() -> None:
    @torch.library.register_fake("mtpgo::mlp_field")  # type: ignore[untyped-decorator]
    def _field_fake(
        z: Tensor, _w1: Tensor, _b1: Tensor, _w2: Tensor, _b2: Tensor, _w3: Tensor, _c: Tensor, wrt: int
    ) -> tuple[Tensor, Tensor]:
        return z.new_empty(z.shape[0]), z.new_empty(z.shape[0], wrt)

    @torch.library.register_fake("mtpgo::mlp_field_backward")  # type: ignore[untyped-decorator]
    def _field_backward_fake(_gv: Tensor, _gg: Tensor, *inputs: Tensor) -> tuple[Tensor, ...]:
        return tuple(torch.empty_like(t) for t in inputs)

    def setup_context(ctx: Any, inputs: tuple[Any, ...], output: tuple[Tensor, Tensor]) -> None:  # noqa: ARG001
        *tensors, wrt = inputs
        ctx.save_for_backward(*tensors)
        ctx.wrt = wrt

    def backward(ctx: Any, grad_value: Tensor | None, grad_grad: Tensor | None) -> tuple[Tensor | None, ...]:
        z, *params = ctx.saved_tensors
        rows = z.shape[0]
        grad_value = z.new_zeros(rows) if grad_value is None else grad_value
        grad_grad = z.new_zeros(rows, ctx.wrt) if grad_grad is None else grad_grad
        grads = torch.ops.mtpgo.mlp_field_backward.default(grad_value, grad_grad, z, *params)
        return (*grads, None)

    torch.library.register_autograd("mtpgo::mlp_field", backward, setup_context=setup_context)


def _register_attention() -> None:
    """The attention weights are saved, not differentiated."""

    @torch.library.register_fake("mtpgo::gatv2_attend")  # type: ignore[untyped-decorator]
    def _attend_fake(
        x_l: Tensor, _x_r: Tensor, _w: Tensor, _mask: Tensor, _w_edge: Tensor, _att: Tensor, _slope: float
    ) -> tuple[Tensor, Tensor]:
        s, a, heads, c = x_l.shape
        return x_l.new_empty(s, a, c), x_l.new_empty(s, a, a, heads)

    @torch.library.register_fake("mtpgo::gatv2_attend_backward")  # type: ignore[untyped-decorator]
    def _backward_fake(
        _grad: Tensor,
        x_l: Tensor,
        x_r: Tensor,
        weight: Tensor,
        w_edge: Tensor,
        att: Tensor,
        _alpha: Tensor,
        _slope: float,
    ) -> tuple[Tensor, ...]:
        return tuple(torch.empty_like(t) for t in (x_l, x_r, weight, w_edge, att))

    def setup_context(ctx: Any, inputs: tuple[Any, ...], output: tuple[Tensor, Tensor]) -> None:
        x_l, x_r, weight, _mask, w_edge, att, slope = inputs
        ctx.save_for_backward(x_l, x_r, weight, w_edge, att, output[1])
        ctx.mark_non_differentiable(output[1])
        ctx.slope = slope

    def backward(ctx: Any, grad: Tensor, _grad_alpha: Tensor | None) -> tuple[Tensor | None, ...]:
        x_l, x_r, weight, w_edge, att, alpha = ctx.saved_tensors
        g_l, g_r, g_w, g_edge, g_att = torch.ops.mtpgo.gatv2_attend_backward.default(
            grad, x_l, x_r, weight, w_edge, att, alpha, ctx.slope
        )
        return g_l, g_r, g_w, None, g_edge, g_att, None

    torch.library.register_autograd("mtpgo::gatv2_attend", backward, setup_context=setup_context)
