"""ONNX export of a model's rollout and its ONNX Runtime runner.

Only fixed-step explicit solvers with closed-form Jacobians export (:func:`exportable`); torchdiffeq's
adaptive/multistep solvers are never exported (their TorchScript trace bakes one step sequence in and is
silently wrong). The export traces the tensor-only rollout with the TorchScript exporter (``dynamo=False``,
opset 18) with a dynamic node count (the scene and agent counts follow from ``batch``); the whole 25-step
rollout is unrolled in the graph.

Export is the slow part of loading a model, so graphs are cached by checkpoint hash plus a fingerprint
of the code that defines the graph (the sources of :mod:`mtpgo.models`, this module, and the torch
version): a changed model implementation never reuses a stale graph. ONNX Runtime's optimised graph is
cached next to it, so that a restart skips both export and graph optimisation.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import logging
import os
import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import ClassVar, Final, Literal

import numpy as np
import onnxruntime as ort
import torch
from torch import Tensor, nn

import mtpgo.models as models_package
from mtpgo.models.predictor import MTPGO
from mtpgo.scene import FEATURE_DIM
from mtpgo.service.backend import ROLLOUT_INPUTS, ROLLOUT_OUTPUTS, rollout_inputs, split
from mtpgo.service.prepare import PreparedScene, SceneOutput

__all__ = [
    "EXPORT_VERSION",
    "OPSET",
    "OnnxRunner",
    "cached_export",
    "cached_path",
    "code_fingerprint",
    "export_rollout",
    "exportable",
]

log = logging.getLogger(__name__)
OPSET: Final[int] = 18
EXPORT_VERSION: Final[str] = "1"  # bump when the exported graph changes for the same checkpoint


def exportable(model: MTPGO) -> bool:
    """Whether the model's rollout exports: a fixed-step explicit solver and closed-form Jacobians."""
    return bool(model.solver.exportable) and model.config.jacobian == "closed"


class _Rollout(nn.Module):
    """The rollout as a module of tensors in, ``(pi, mean, cov)`` out."""

    def __init__(self, model: MTPGO) -> None:
        super().__init__()
        self.model = model

    def forward(
        self, x: Tensor, hist_mask: Tensor, batch: Tensor, length: Tensor, width: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        pred = self.model.rollout(x, hist_mask, batch, length, width)
        return pred.pi, pred.mean, pred.cov


def _sample_inputs(model: MTPGO) -> tuple[Tensor, ...]:
    """Two scenes (3 and 2 agents), every agent present at every step (so every step has edges)."""
    gen = torch.Generator().manual_seed(0)
    batch = torch.tensor([0, 0, 0, 1, 1])
    n, steps = len(batch), model.config.num_history
    x = torch.randn(n, steps, FEATURE_DIM, generator=gen)
    hist_mask = torch.ones(n, steps, dtype=torch.bool)
    length = 4.0 + torch.rand(n, generator=gen)
    width = 1.8 + 0.2 * torch.rand(n, generator=gen)
    return x, hist_mask, batch, length, width


@contextlib.contextmanager
def _fast_trace_export() -> Iterator[None]:
    """Skip the TorchScript exporter's graph lint (a debug check, over half the time of a rollout)."""
    lint = torch._C._jit_pass_lint
    torch._C._jit_pass_lint = lambda Graph: None  # noqa: ARG005 (torch's parameter name)
    try:
        yield
    finally:
        torch._C._jit_pass_lint = lint


def export_rollout(model: MTPGO, path: Path) -> None:
    """Export ``model``'s rollout to an ONNX file (written atomically).

    Inputs :data:`~mtpgo.service.backend.ROLLOUT_INPUTS` (dynamic ``nodes``), outputs
    ``pi`` (N, M), ``mean`` (N, M, H, 2), ``cov`` (N, M, H, 2, 2).

    Raises:
        ValueError: the model does not export (:func:`exportable`).
    """
    if not exportable(model):
        raise ValueError(f"{model.config.model_id} does not export (solver or Jacobian not exportable)")
    nodes = {0: "nodes"}
    axes = {name: nodes for name in (*ROLLOUT_INPUTS, *ROLLOUT_OUTPUTS)}
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    start = time.perf_counter()
    with _fast_trace_export(), torch.no_grad(), warnings.catch_warnings():
        # shape asserts and masks, by design (TracerWarning is public but not in torch.jit.__all__)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)  # type: ignore[attr-defined]
        warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript exporter, chosen on purpose
        warnings.filterwarnings("ignore", "Exporting aten::index operator with indices of type Byte")  # 1-D
        torch.onnx.export(
            _Rollout(model.eval()),
            _sample_inputs(model),
            str(tmp),
            dynamo=False,
            opset_version=OPSET,
            input_names=list(ROLLOUT_INPUTS),
            output_names=list(ROLLOUT_OUTPUTS),
            dynamic_axes=axes,
        )
    tmp.replace(path)
    log.info("exported %s to %s in %.1f s", model.config.model_id, path, time.perf_counter() - start)


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """Hash of everything that shapes an exported graph besides the checkpoint (12 hex digits)."""
    digest = hashlib.sha256(f"{EXPORT_VERSION}|{torch.__version__}|{OPSET}".encode())
    sources = [*sorted(Path(models_package.__file__).parent.rglob("*.py")), Path(__file__)]
    for source in sources:
        digest.update(source.name.encode())
        digest.update(source.read_bytes())
    return digest.hexdigest()[:12]


def cached_path(sha256: str, cache_dir: Path) -> Path:
    """Where the graph of a checkpoint (hash ``sha256``) lives in ``cache_dir`` under this code."""
    return cache_dir / f"{sha256[:24]}-{code_fingerprint()}.onnx"


def cached_export(model: MTPGO, sha256: str, cache_dir: Path) -> Path:
    """The ONNX file of a checkpoint (hash ``sha256``) in ``cache_dir``, exported on a miss."""
    cache_dir.mkdir(parents=True, exist_ok=True)
    path = cached_path(sha256, cache_dir)
    if path.is_file():
        log.info("using cached ONNX graph %s for %s", path.name, model.config.model_id)
    else:
        export_rollout(model, path)
    return path


class OnnxRunner:
    """ONNX Runtime execution of an exported rollout.

    Args:
        path: the exported graph (:func:`export_rollout`).
        threads: intra-op threads (1: scale with processes, not threads).
    """

    backend: ClassVar[Literal["onnx"]] = "onnx"

    def __init__(self, path: Path, threads: int = 1) -> None:
        self.path = path
        optimised = path.with_suffix(".ort-opt.onnx")
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.log_severity_level = 3  # the dynamic-shape graph triggers harmless shape warnings
        source = path
        if optimised.is_file() and optimised.stat().st_mtime >= path.stat().st_mtime:
            source = optimised
            options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
        else:
            options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
            options.optimized_model_filepath = str(optimised)
        start = time.perf_counter()
        self.session = ort.InferenceSession(str(source), options, providers=["CPUExecutionProvider"])
        log.info("ONNX Runtime session for %s in %.1f s", source.name, time.perf_counter() - start)
        self.input_names = [i.name for i in self.session.get_inputs()]  # unused inputs are pruned

    def __repr__(self) -> str:
        return f"OnnxRunner({self.path.name!r})"

    def __call__(self, scenes: list[PreparedScene]) -> list[SceneOutput]:
        """Run one graph batch."""
        inputs = rollout_inputs(scenes)
        feed = {name: np.ascontiguousarray(inputs[name].numpy()) for name in self.input_names}
        pi, mean, cov = self.session.run(list(ROLLOUT_OUTPUTS), feed)
        return split(scenes, pi, mean, cov)
