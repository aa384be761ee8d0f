"""The C++ kernel of the NODE fields (:mod:`mtpgo.models.native`) against ScalarMLP's tensor formulas.

It builds the extension with the attention's (about 40 s on a cold cache). Inside compiled rollout
steps the NODE models are compared by tests/models/test_compiled.py (slow).
"""

from __future__ import annotations

import shutil

import pytest
import torch
from torch import Tensor

from mtpgo.models import native
from mtpgo.models.compiled import COMPILE_ENV
from mtpgo.models.motion.neural import ScalarMLP

pytestmark = pytest.mark.skipif(shutil.which("c++") is None, reason="no C++ compiler")


def _outputs(
    mlp: ScalarMLP, z: Tensor, wrt: int, compile_on: str, monkeypatch: pytest.MonkeyPatch
) -> list[Tensor]:
    """Value, gradient, and the gradients of a weighted sum of both with respect to z and the weights."""
    monkeypatch.setenv(COMPILE_ENV, compile_on)  # on: the kernel (eager calls); off: the formulas
    mlp.zero_grad(set_to_none=True)
    z = z.detach().requires_grad_(True)
    value, grad = mlp.value_and_grad(z, wrt)
    gen = torch.Generator().manual_seed(7)
    weights = (
        torch.randn(value.shape, generator=gen, dtype=z.dtype),
        torch.randn(grad.shape, generator=gen, dtype=z.dtype),
    )
    ((value * weights[0]).sum() + (grad * weights[1]).sum()).backward()
    assert z.grad is not None
    return [value.detach(), grad.detach(), z.grad, *(p.grad for p in mlp.parameters() if p.grad is not None)]


# 37 rows: whole SIMD blocks and a partial one; 5 and 20 hidden units: no multiple of a vector's width
@pytest.mark.parametrize(
    ("hidden", "wrt", "lead"), [(16, 2, (37,)), (5, 3, (4, 9)), (20, 1, (37,)), (16, 2, (0,))]
)
def test_kernel_gives_the_formulas_values_and_gradients(
    hidden: int, wrt: int, lead: tuple[int, ...], monkeypatch: pytest.MonkeyPatch
) -> None:
    assert native.field_op() is not None, "the extension did not build (see the warning logged)"
    torch.manual_seed(hidden)
    mlp = ScalarMLP(3, hidden).double()
    z = torch.randn(*lead, 3, dtype=torch.float64)
    fused = _outputs(mlp, z, wrt, "1", monkeypatch)
    plain = _outputs(mlp, z, wrt, "0", monkeypatch)
    assert len(fused) == len(plain) == 9  # value, gradient, z; two hidden layers' and the output's weights
    assert fused[0].shape == lead and fused[1].shape == (*lead, wrt)
    for got, want in zip(fused, plain, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)


def test_kernel_in_float32_is_within_rounding(monkeypatch: pytest.MonkeyPatch) -> None:
    torch.manual_seed(0)
    mlp = ScalarMLP(3, 16)
    z = 3 * torch.randn(500, 3)
    for got, want in zip(
        _outputs(mlp, z, 2, "1", monkeypatch), _outputs(mlp, z, 2, "0", monkeypatch), strict=True
    ):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-5)  # sums over 500 rows


def test_kernel_gradients_pass_gradcheck() -> None:
    op = native.field_op()
    assert op is not None
    gen = torch.Generator().manual_seed(3)

    def rand(*shape: int) -> Tensor:
        return torch.randn(*shape, generator=gen, dtype=torch.float64).requires_grad_()

    inputs = (rand(19, 3), rand(4, 3), rand(4), rand(4, 4), rand(4), rand(1, 4), rand(1))

    def field(
        z: Tensor, w1: Tensor, b1: Tensor, w2: Tensor, b2: Tensor, w3: Tensor, c: Tensor
    ) -> tuple[Tensor, Tensor]:
        return op(z, w1, b1, w2, b2, w3, c, 2)

    assert torch.autograd.gradcheck(field, inputs)


def test_only_two_hidden_layers_take_the_kernel(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(COMPILE_ENV, "1")
    z = torch.randn(8, 3)
    assert ScalarMLP(3, 16, layers=2)._kernel(z) is not None
    assert ScalarMLP(3, 16, layers=3)._kernel(z) is None
    assert ScalarMLP(3, 16)._kernel(z.half()) is None
    monkeypatch.setenv(COMPILE_ENV, "0")
    assert ScalarMLP(3, 16)._kernel(z) is None


def test_tracing_for_export_sees_the_formulas(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(COMPILE_ENV, "1")
    mlp = ScalarMLP(3, 16).requires_grad_(False)
    z = torch.randn(10, 3)
    with torch.no_grad():
        traced = torch.jit.trace(lambda t: mlp.value_and_grad(t, 2), (z,), check_trace=False)
        kinds = {node.kind() for node in traced.graph.nodes()}
        assert not any(k.startswith("mtpgo::") for k in kinds), kinds
        for got, want in zip(traced(z), mlp.value_and_grad(z, 2), strict=True):
            torch.testing.assert_close(got, want)


def test_torch_func_transforms_take_the_formulas(monkeypatch: pytest.MonkeyPatch) -> None:
    # the autodiff Jacobians (ModelConfig.jacobian = "autodiff") vmap a jacrev over the fields
    mlp = ScalarMLP(3, 16).double()
    z = torch.randn(6, 3, dtype=torch.float64)

    def jacobians() -> Tensor:
        jac: Tensor = torch.func.vmap(torch.func.jacrev(lambda row: mlp.value_and_grad(row, 2)[1]))(z)
        return jac

    monkeypatch.setenv(COMPILE_ENV, "1")
    fused = jacobians()
    monkeypatch.setenv(COMPILE_ENV, "0")
    torch.testing.assert_close(fused, jacobians())
