"""The oneDNN matrix product of the linear layers: values, gradients, where it applies, compiled."""

from __future__ import annotations

import shutil

import pytest
import torch
from torch import Tensor, nn

from mtpgo.models import native, onednn
from mtpgo.models.compiled import COMPILE_ENV

pytestmark = pytest.mark.skipif(not onednn.available(), reason="this torch has no oneDNN")
ROWS = onednn.MIN_ROWS + 44


def operands(seed: int, outputs: int = 40) -> tuple[Tensor, Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(ROWS, 24, generator=gen), torch.randn(outputs, 24, generator=gen)


# 40 outputs: the weight's gradient is taken transposed (the inputs are narrower), 16: as it is;
# the C++ op (where the extension is built) and the Python op
@pytest.mark.parametrize("product", ["cpp", "python"])
@pytest.mark.parametrize("outputs", [40, 16])
@pytest.mark.parametrize("layout", ["rows", "columns", "sliced", "expanded"])
def test_product_and_gradients_equal_torch_for_any_strides(
    layout: str, outputs: int, product: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    if product == "python":
        monkeypatch.setattr(native, "attend_op", lambda: None)
    elif shutil.which("c++") is None:
        pytest.skip("no C++ compiler")
    else:
        assert native.attend_op() is not None
    a, b = operands(0, outputs)
    if layout == "columns":
        a = a.t().contiguous().t()
    elif layout == "sliced":
        a = torch.cat([a, a], dim=1)[:, 5:29]
    elif layout == "expanded":
        a = a[:1].expand(ROWS, 24)
    a, b = a.detach().requires_grad_(True), b.detach().requires_grad_(True)
    out = onednn.mm_nt(a, b)
    torch.testing.assert_close(out, a @ b.t())
    grad = torch.randn_like(out)
    got = torch.autograd.grad(out, (a, b), grad)
    want = torch.autograd.grad(a @ b.t(), (a, b), grad)
    for g, w in zip(got, want, strict=True):
        torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-4)


@pytest.mark.skipif(shutil.which("c++") is None, reason="no C++ compiler")
@pytest.mark.parametrize("shape", [(300, 24), (37, 5), (16, 16), (1, 40), (40, 1), (0, 3)])
def test_the_transposing_copy_equals_torchs(shape: tuple[int, int]) -> None:
    assert native.attend_op() is not None  # the extension, built
    x = torch.randn(*shape)
    assert torch.equal(torch.ops.mtpgo.transposed(x), x.t().contiguous())
    strided = torch.randn(shape[0], 2 * shape[1])[:, ::2]  # rows of stride 2: copied first
    assert torch.equal(torch.ops.mtpgo.transposed(strided), strided.t().contiguous())


def _calls(monkeypatch: pytest.MonkeyPatch, name: str = "mm_nt") -> list[int]:
    """The row counts of the calls of ``onednn.<name>`` from now on (the function still runs)."""
    calls: list[int] = []
    product = getattr(onednn, name)

    def spy(a: Tensor, b: Tensor) -> Tensor:
        calls.append(a.shape[0])
        return product(a, b)

    monkeypatch.setattr(onednn, name, spy)
    return calls


@pytest.mark.skipif(shutil.which("c++") is None, reason="no C++ compiler")
def test_the_product_is_the_cpp_op_where_the_extension_is_built(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _calls(monkeypatch, "_mm_nt_python")
    a, b = operands(3)
    assert native.attend_op() is not None
    torch.testing.assert_close(onednn.mm_nt(a, b), a @ b.t())
    assert calls == []
    monkeypatch.setattr(native, "attend_op", lambda: None)  # not built: the Python op
    torch.testing.assert_close(onednn.mm_nt(a, b), a @ b.t())
    assert calls == [ROWS]


def test_linear_takes_onednn_only_where_it_applies(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _calls(monkeypatch)
    layer = onednn.Linear(24, 40)
    x = torch.randn(2, ROWS // 2, 24)
    monkeypatch.setenv(COMPILE_ENV, "1")
    torch.testing.assert_close(layer(x), nn.functional.linear(x, layer.weight, layer.bias))
    assert calls == [x.shape[0] * x.shape[1]]
    layer(x[:, :10])  # too few rows
    layer.double()(x.double())  # oneDNN's product is float32 only
    torch.jit.trace(layer.float(), x, check_trace=False)  # exported graphs keep F.linear
    monkeypatch.setenv(COMPILE_ENV, "0")  # switched off with compilation (the test suite, the service)
    layer(x)
    assert len(calls) == 1
    assert set(layer.state_dict()) == set(nn.Linear(24, 40).state_dict())  # checkpoints unchanged


def test_compiled_linear_matches_eager(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(COMPILE_ENV, "1")
    torch.manual_seed(0)
    layer = onednn.Linear(24, 40)
    x = torch.randn(ROWS, 24, requires_grad=True)

    def f(x: Tensor) -> Tensor:
        return torch.tanh(layer(x)).sum()

    got = torch.compile(f, dynamic=True)(x)
    (g_x,) = torch.autograd.grad(got, (x,))
    want = torch.tanh(nn.functional.linear(x, layer.weight, layer.bias)).sum()
    (w_x,) = torch.autograd.grad(want, (x,))
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(g_x, w_x, rtol=1e-4, atol=1e-5)
