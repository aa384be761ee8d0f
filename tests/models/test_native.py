"""The C++ GATv2 attention (:mod:`mtpgo.models.native`) against the GAT+ layer's tensor formulas.

It builds the extension (about 40 s on a cold cache; a C++ compiler is needed, as for inductor).
Inside compiled rollout steps it is compared by tests/models/test_compiled.py (slow).
"""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from mtpgo.models import native
from mtpgo.models.compiled import COMPILE_ENV
from mtpgo.models.dense import DenseGraph, dense_mask, dense_slots, dense_sq_dist
from mtpgo.models.network import NEGATIVE_SLOPE, GATPlus

pytestmark = pytest.mark.skipif(shutil.which("c++") is None, reason="no C++ compiler")


def _graph(seed: int, dtype: torch.dtype) -> DenseGraph:
    """Scenes of 1-5 agents, some absent (agents without neighbours, rows of padding)."""
    gen = torch.Generator().manual_seed(seed)
    counts = torch.randint(1, 6, (7,), generator=gen)
    batch = torch.repeat_interleave(torch.arange(7), counts)
    slots = dense_slots(batch)
    present = torch.rand(batch.numel(), generator=gen) > 0.25
    pos = 20 * torch.randn(batch.numel(), 2, generator=gen, dtype=dtype)
    return DenseGraph(slots.node, slots.slot, dense_mask(slots, present), dense_sq_dist(slots, pos))


def _layer_outputs(
    compile_on: str,
    heads: int,
    channels: int,
    monkeypatch: pytest.MonkeyPatch,
    dtype: torch.dtype = torch.float64,
) -> list[torch.Tensor]:
    monkeypatch.setenv(COMPILE_ENV, compile_on)  # on: the C++ kernel (eager calls); off: the formulas
    graph = _graph(heads, dtype)
    torch.manual_seed(heads)
    layer = GATPlus(6, channels, heads=heads).to(dtype)
    x = torch.randn(graph.slot.numel(), 6, dtype=dtype, requires_grad=True)
    out = layer(x, graph)
    out.backward(torch.randn(out.shape, dtype=dtype, generator=torch.Generator().manual_seed(9)))
    assert x.grad is not None
    return [out.detach(), x.grad, *(p.grad for p in layer.parameters() if p.grad is not None)]


# channels: less than one SIMD vector, and two whole float64 vectors of 8 (or one of 16) plus a tail
@pytest.mark.parametrize(("heads", "channels"), [(1, 5), (2, 5), (1, 19), (2, 19)])
def test_kernel_gives_the_formulas_values_and_gradients(
    heads: int, channels: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert native.attend_op() is not None, "the extension did not build (see the warning logged)"
    fused = _layer_outputs("1", heads, channels, monkeypatch)
    plain = _layer_outputs("0", heads, channels, monkeypatch)
    assert len(fused) == len(plain) == 8  # the output; x, lin_l, lin_r, att, lin_edge, lin, the bandwidth
    for got, want in zip(fused, plain, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)


# the models' width (12 whole float32 vectors of 16), and two vectors plus a tail
@pytest.mark.parametrize(("heads", "channels"), [(1, 192), (2, 37)])
def test_kernel_in_float32_gives_the_formulas_values_and_gradients(
    heads: int, channels: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert native.attend_op() is not None
    fused = _layer_outputs("1", heads, channels, monkeypatch, torch.float32)
    plain = _layer_outputs("0", heads, channels, monkeypatch, torch.float32)
    for got, want in zip(fused, plain, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-5)


def test_kernel_gradients_pass_gradcheck() -> None:
    op = native.attend_op()
    assert op is not None
    graph = _graph(3, torch.float64)
    s, a = graph.node.shape
    gen = torch.Generator().manual_seed(4)

    def rand(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=gen, dtype=torch.float64).requires_grad_()

    inputs = (rand(s, a, 2, 3), rand(s, a, 2, 3), torch.rand(s, a, a, dtype=torch.float64).requires_grad_())
    params = (rand(2, 3), rand(2, 3))
    assert torch.autograd.gradcheck(
        lambda xl, xr, w, we, att: op(xl, xr, w, graph.mask, we, att, NEGATIVE_SLOPE), (*inputs, *params)
    )


def test_tracing_for_export_sees_the_formulas(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(COMPILE_ENV, "1")
    graph = _graph(5, torch.float32)
    layer = GATPlus(4, 3).requires_grad_(False)  # parameters become constants of the trace
    x = torch.randn(graph.slot.numel(), 4)
    with torch.no_grad():
        traced = torch.jit.trace(lambda t: layer(t, graph), (x,), check_trace=False)
        kinds = {node.kind() for node in traced.graph.nodes()}
        assert "aten::softmax" in kinds and not any(k.startswith("mtpgo::") for k in kinds), kinds
        torch.testing.assert_close(traced(x), layer(x, graph))


def test_a_failed_build_keeps_the_formulas(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setenv(COMPILE_ENV, "1")
    monkeypatch.setattr(native._State, "op", None)
    monkeypatch.setattr(native._State, "failed", False)

    def no_compiler() -> None:
        raise RuntimeError("no compiler")

    monkeypatch.setattr(native, "_load", no_compiler)
    with caplog.at_level(logging.WARNING, logger="mtpgo.models.native"):
        assert native.attend_op() is None
        assert native.attend_op() is None  # tried once
    assert caplog.text.count("could not be built") == 1
    graph = _graph(6, torch.float32)
    layer = GATPlus(4, 3)
    x = torch.randn(graph.slot.numel(), 4)
    monkeypatch.setenv(COMPILE_ENV, "0")
    want = layer(x, graph)
    monkeypatch.setenv(COMPILE_ENV, "1")
    torch.testing.assert_close(layer(x, graph), want)


@pytest.mark.timeout(600)
def test_a_lock_left_by_a_killed_build_does_not_hang_the_next(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # torch waits for its lock file as long as it exists; a build killed mid-way leaves it behind
    monkeypatch.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path))
    build, _ = native.build_directory()
    build.mkdir(parents=True)
    (build / "lock").touch()
    code = "from mtpgo.models import native; assert native.attend_op() is not None"
    done = subprocess.run(
        [sys.executable, "-c", code], env=os.environ.copy(), timeout=300, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert not (build / "lock").exists()


def test_every_checkout_builds_from_the_same_copies_of_the_sources() -> None:
    # torch's build file names its sources by path: a checkout's own paths made others rebuild
    assert native.attend_op() is not None
    build, _ = native.build_directory()
    rules = (build / "build.ninja").read_text()
    assert str(build / "src" / "gatv2.cpp") in rules
    assert str(Path(native.__file__).parent) not in rules
