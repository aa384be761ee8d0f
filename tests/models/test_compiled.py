"""The compiled kernels (:mod:`mtpgo.models.compiled`): the hand-written GATv2 backward, the eager
fallbacks, and (slow: inductor compiles for about a minute per kernel on a cold cache) compiled
predictions (each rollout step compiled whole) and gradients against the eager ones."""

from __future__ import annotations

from typing import Any

import pytest
import torch

from mtpgo.models import compiled
from mtpgo.models.build import build_model
from mtpgo.models.compiled import COMPILE_ENV, Compiled, small_matmul
from mtpgo.models.dense import _FusedScores, gatv2_scores
from mtpgo.models.losses import LossSchedule, training_loss
from mtpgo.models.random_scenes import random_batch

torch.set_num_threads(1)


@pytest.mark.parametrize("heads", [1, 2])
def test_fused_scores_backward_matches_autograd(heads: int, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(COMPILE_ENV, "0")  # the same formulas, run eagerly
    gen = torch.Generator().manual_seed(heads)
    s, a, c = 3, 4, 5

    def rand(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=gen, dtype=torch.float64).requires_grad_()

    inputs = (rand(s, a, heads, c), rand(s, a, heads, c), rand(s, a, a), rand(heads, c), rand(heads, c))
    assert torch.autograd.gradcheck(lambda *t: _FusedScores.apply(*t, 0.2), inputs)
    torch.testing.assert_close(_FusedScores.apply(*inputs, 0.2), gatv2_scores(*inputs, 0.2))


@pytest.mark.parametrize(
    ("left", "right"), [((7, 8, 4, 4), (7, 8, 4, 4)), ((7, 8, 2, 2), (2, 5)), ((5, 3), (7, 8, 3, 5))]
)
def test_small_matmul_is_the_matrix_product_in_and_out_of_compiled_regions(
    left: tuple[int, ...], right: tuple[int, ...]
) -> None:
    gen = torch.Generator().manual_seed(len(left))
    a = torch.randn(*left, generator=gen, dtype=torch.float64)
    b = torch.randn(*right, generator=gen, dtype=torch.float64)
    graphs: list[torch.fx.GraphModule] = []

    def record(gm: torch.fx.GraphModule, _inputs: Any) -> Any:
        graphs.append(gm)
        return gm.forward

    # a backend that only records dynamo's graph: the traced (broadcast) form runs, uncompiled
    inside = torch.compile(small_matmul, backend=record, fullgraph=True)(a, b)
    ops = {str(node.target) for gm in graphs for node in gm.graph.nodes}
    assert graphs and not any("matmul" in op for op in ops), ops
    torch.testing.assert_close(inside, a @ b, rtol=1e-12, atol=1e-12)
    assert torch.equal(small_matmul(a, b), a @ b)


def _boom(*_args: Any, **_kwargs: Any) -> Any:
    raise RuntimeError("no compiler")


def test_compile_failure_falls_back_to_eager_once(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setenv(COMPILE_ENV, "1")
    monkeypatch.setattr(torch, "compile", lambda _fn, **_kw: _boom)
    calls = []

    def double(x: torch.Tensor) -> torch.Tensor:
        calls.append(1)
        return 2 * x

    fn = Compiled(double)
    assert fn(torch.ones(2)).tolist() == [2.0, 2.0]
    assert "failed, running it eagerly" in caplog.text
    assert fn(torch.ones(3)).tolist() == [2.0] * 3 and len(calls) == 2  # eager from then on


def test_input_errors_still_raise_and_do_not_disable_compiling(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(COMPILE_ENV, "1")
    monkeypatch.setattr(torch, "compile", lambda fn, **_kw: fn)  # "compiled" = the function itself
    fn = Compiled(lambda x: x.view(5))
    with pytest.raises(RuntimeError, match="shape"):
        fn(torch.ones(2))
    assert not fn._failed


@pytest.mark.parametrize(
    ("env", "numel", "compiles"), [("0", 10, False), ("off", 10, False), ("1", 1, False), ("1", 10, True)]
)
def test_switch_and_small_inputs_run_eagerly(
    env: str, numel: int, compiles: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(COMPILE_ENV, env)
    used = []
    monkeypatch.setattr(torch, "compile", lambda fn, **_kw: lambda *a: used.append(1) or fn(*a))
    fn = Compiled(lambda x: x + 1, min_numel=5)
    assert fn(torch.zeros(numel)).sum().item() == numel
    assert bool(used) == compiles
    assert compiled.compile_enabled() == (env == "1")


def _outputs(
    motion: str, compile_on: str, monkeypatch: pytest.MonkeyPatch, dtype: torch.dtype
) -> list[torch.Tensor]:
    monkeypatch.setenv(COMPILE_ENV, compile_on)
    torch.manual_seed(0)
    model = build_model({"motion": motion, "solver": "rk4"}).to(dtype)
    # 8 scenes: every compiled kernel is above its eager-size threshold; inference and training run
    # each rollout step compiled whole (training with inductor's backward), and one scene is a
    # compilation of its own (float32 only: each compiles for minutes on a cold cache)
    batch = random_batch(3, agents=(8, 9, 10, 7, 9, 8, 10, 9), history=model.config.num_history)
    one = random_batch(4, agents=(9,), history=model.config.num_history)
    for key in ("x", "y", "length", "width"):
        batch[key], one[key] = batch[key].to(dtype), one[key].to(dtype)
    model.eval()
    with torch.inference_mode():
        infer = [*model(batch), *(model(one) if dtype == torch.float32 else ())]
    model.train()
    pred = model(batch)
    weights = LossSchedule(epochs=40, components=model.config.components).at(epoch=20)
    loss, _ = training_loss(*pred, batch.y, batch.fut_mask, weights)
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    return [*infer, loss.detach(), *grads]


@pytest.mark.slow
@pytest.mark.timeout(3600)  # each model compiles its steps whole (float64, float32; 1 and 8 scenes; training)
@pytest.mark.parametrize("motion", ["2xi", "st", "node2"])
def test_compiled_model_matches_eager(motion: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # float64: the same function (to rounding of a long rollout)
    eager = _outputs(motion, "0", monkeypatch, torch.float64)
    fused = _outputs(motion, "1", monkeypatch, torch.float64)
    assert len(eager) == len(fused)
    for got, want in zip(fused, eager, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-9 * (1.0 + float(want.abs().max())))
    # float32: within the ONNX parity tolerances; gradients 10x looser than the dense-vs-PyG test's, as
    # fused and eager rounding put a few pre-activations on opposite sides of the LeakyReLU's kink
    pi, mean, cov, kin, pi_1, mean_1, cov_1, kin_1, loss, *grads = zip(
        _outputs(motion, "1", monkeypatch, torch.float32),
        _outputs(motion, "0", monkeypatch, torch.float32),
        strict=True,
    )
    for p, mu, sigma, k in ((pi, mean, cov, kin), (pi_1, mean_1, cov_1, kin_1)):
        torch.testing.assert_close(*p, rtol=0.0, atol=1e-5)
        torch.testing.assert_close(*mu, rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(*sigma, rtol=1e-3, atol=1e-5)
        torch.testing.assert_close(*k, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(*loss, rtol=1e-4, atol=1e-5)
    for got, want in grads:
        torch.testing.assert_close(got, want, rtol=1e-3, atol=1e-4 * (1.0 + float(want.abs().max())))
