"""Small matrices entry by entry (mtpgo.models.entries): the algebra against torch's, zeros skipped."""

from __future__ import annotations

import pytest
import torch

from mtpgo.models.entries import Matrix, Vector, add, mul, sandwich

DTYPE = torch.float64


def random_matrix(lead: tuple[int, ...], n: int, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(*lead, n, n, generator=gen, dtype=DTYPE)


def test_products_and_sums_equal_torch_on_dense_matrices() -> None:
    a, b = random_matrix((3, 2), 4, 0), random_matrix((3, 2), 4, 1)
    like = a[..., 0]
    torch.testing.assert_close(Matrix.of(a).matmul(Matrix.of(b)).tensor(like), a @ b)
    torch.testing.assert_close((Matrix.of(a) + 0.5 * Matrix.of(b)).tensor(like), a + 0.5 * b)
    v = a[..., 0]
    torch.testing.assert_close((Vector.of(v) + 2.0 * Vector.of(v)).tensor(v), 3 * v)


def test_sandwich_is_f_p_f_transpose_and_exactly_symmetric() -> None:
    f, r = random_matrix((5,), 4, 2), random_matrix((5,), 4, 3)
    p = r @ r.transpose(-1, -2)
    out = sandwich(Matrix.of(f), Matrix.symmetric(p)).tensor(p[..., 0])
    torch.testing.assert_close(out, f @ p @ f.transpose(-1, -2))
    assert torch.equal(out, out.transpose(-1, -2))


def test_structural_zeros_and_ones_are_skipped() -> None:
    x = torch.randn(3, dtype=DTYPE)
    assert mul(0.0, x) == 0.0 and mul(x, 0.0) == 0.0
    assert mul(1.0, x) is x and add(0.0, x) is x and add(x, 0.0) is x
    # an upper-triangular pattern stays one: the product's lower entries are constants
    upper = Matrix([[1.0, x], [0.0, 1.0]])
    prod = upper.matmul(upper)
    assert prod.rows[1][0] == 0.0 and prod.rows[1][1] == 1.0
    torch.testing.assert_close(prod.rows[0][1], 2 * x)


def test_constants_are_filled_in_at_the_broadcast_shape() -> None:
    x = torch.randn(2, 3, dtype=DTYPE)
    col = torch.randn(2, 1, dtype=DTYPE)
    out = Matrix([[x, 0.0], [col, 1.0]]).tensor(x)
    assert out.shape == (2, 3, 2, 2) and out.dtype == DTYPE
    torch.testing.assert_close(out[..., 1, 0], col.expand(2, 3))
    assert (out[..., 0, 1] == 0).all() and (out[..., 1, 1] == 1).all()
    assert Vector([1.0, 2.0]).tensor(x).shape == (2, 2)  # constants only: ``like``'s leading shape


def test_a_constant_state_entry_is_refused() -> None:
    with pytest.raises(TypeError, match=r"entry 1 is the constant 0\.0"):
        Vector([torch.zeros(2), 0.0]).at(1)
