r"""Tiny vectors and matrices held entry by entry: the motion models' rollout inside compiled steps.

A motion model's state (..., S) and its Jacobians (..., S, S) are tensors whose last axes hold 4-6
entries. Compiled, inductor runs its loops along those short axes (16-lane vectors over 4 entries) and
the backward of the stacks and products writes (N M, S, S) intermediates. Held as entries, each one a
tensor over the agents and components (...) or a Python float known when the graph is traced
(``0.0``: a structural zero), every operation is elementwise over the agents: inductor fuses a whole
solver step, Jacobian and covariance update into loops along them, and products skip the zeros
(the orientation models' Jacobian has 5 non-zeros of 16). ST's RK4 step and EKF update at 9600 agent
components, forward and backward: 13.4 -> 2.0 ms (docs/speed.md).

The classes support ``+``, multiplication by a float and :meth:`Matrix.matmul`, so the one
Runge-Kutta stage loop of :mod:`mtpgo.models.solvers` runs on them as on tensors. Eager and exported
graphs keep the (..., S, S) tensors: there one batched product is one operation, here up to S^3.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import torch
from torch import Tensor

__all__ = ["Entry", "Matrix", "Vector", "add", "mul", "sandwich"]

Entry = Tensor | float
"""A tensor over the leading dimensions, or a constant (``0.0`` is a structural zero)."""


def _zero(a: Entry) -> bool:
    return isinstance(a, float) and a == 0.0


def _one(a: Entry) -> bool:
    return isinstance(a, float) and a == 1.0


def add(a: Entry, b: Entry) -> Entry:
    """``a + b`` skipping structural zeros."""
    if _zero(a):
        return b
    if _zero(b):
        return a
    return a + b


def mul(a: Entry, b: Entry) -> Entry:
    """``a * b`` skipping structural zeros and ones."""
    if _zero(a) or _zero(b):
        return 0.0
    if _one(a):
        return b
    if _one(b):
        return a
    return a * b


def _sum(terms: Iterable[Entry]) -> Entry:
    out: Entry = 0.0
    for term in terms:
        out = add(out, term)
    return out


def _dense(entries: Sequence[Entry], like: Tensor) -> list[Tensor]:
    """The entries as tensors of one broadcast shape (constants filled in), ``like``'s dtype.

    ``broadcast_tensors`` and one ``zeros_like``: the fewest nodes in an exported graph.
    """
    tensors = torch.broadcast_tensors(*[e for e in entries if isinstance(e, Tensor)])
    constants: dict[float, Tensor] = {}
    if len(tensors) < len(entries):
        zero = torch.zeros_like(tensors[0]) if tensors else like.new_zeros(like.shape[:-1])
        for c in dict.fromkeys(e for e in entries if not isinstance(e, Tensor)):
            constants[c] = zero if c == 0.0 else zero + c
    it = iter(tensors)
    return [next(it) if isinstance(e, Tensor) else constants[e] for e in entries]


class Vector:
    """A small vector of entries (a state, a derivative)."""

    __slots__ = ("items",)

    def __init__(self, items: Sequence[Entry]) -> None:
        self.items: tuple[Entry, ...] = tuple(items)

    @classmethod
    def of(cls, t: Tensor) -> Vector:
        """The entries of ``t`` (..., S) along its last axis."""
        return cls(t.unbind(-1))

    def __len__(self) -> int:
        return len(self.items)

    def at(self, i: int) -> Tensor:
        """Entry ``i``, which must be a tensor (states are; derivatives may hold constants)."""
        e = self.items[i]
        if not isinstance(e, Tensor):
            raise TypeError(f"entry {i} is the constant {e!r}, not a tensor")
        return e

    def __add__(self, other: Vector) -> Vector:
        return Vector([add(a, b) for a, b in zip(self.items, other.items, strict=True)])

    def __rmul__(self, c: float) -> Vector:
        return Vector([mul(c, a) for a in self.items])

    def identity(self) -> Matrix:
        """The (S, S) identity, the Jacobian of this vector with respect to itself."""
        return Matrix.identity(len(self))

    def tensor(self, like: Tensor) -> Tensor:
        """As a (..., S) tensor of ``like``'s dtype and device."""
        return torch.stack(_dense(self.items, like), dim=-1)


class Matrix:
    """A small matrix of entries (a Jacobian, a covariance), rows of equal length."""

    __slots__ = ("rows",)

    def __init__(self, rows: Sequence[Sequence[Entry]]) -> None:
        self.rows: tuple[tuple[Entry, ...], ...] = tuple(tuple(r) for r in rows)

    @classmethod
    def identity(cls, n: int) -> Matrix:
        """The (n, n) identity of constants."""
        return cls([[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)])

    @classmethod
    def symmetric(cls, t: Tensor) -> Matrix:
        """The entries of a symmetric ``t`` (..., S, S): its upper triangle, mirrored."""
        n = t.shape[-1]
        upper = {(i, j): t[..., i, j] for i in range(n) for j in range(i, n)}
        return cls([[upper[min(i, j), max(i, j)] for j in range(n)] for i in range(n)])

    @classmethod
    def of(cls, t: Tensor) -> Matrix:
        """The entries of ``t`` (..., S, S)."""
        return cls([list(row.unbind(-1)) for row in t.unbind(-2)])

    def __add__(self, other: Matrix) -> Matrix:
        return Matrix(
            [
                [add(a, b) for a, b in zip(r, s, strict=True)]
                for r, s in zip(self.rows, other.rows, strict=True)
            ]
        )

    def __rmul__(self, c: float) -> Matrix:
        return Matrix([[mul(c, a) for a in r] for r in self.rows])

    def matmul(self, other: Matrix) -> Matrix:
        """``self @ other`` (a method: dynamo does not trace ``@`` of Python objects)."""
        cols = list(zip(*other.rows, strict=True))
        return Matrix([[_sum(mul(a, b) for a, b in zip(r, c, strict=True)) for c in cols] for r in self.rows])

    def tensor(self, like: Tensor) -> Tensor:
        """As a (..., R, C) tensor of ``like``'s dtype and device."""
        flat = _dense([e for r in self.rows for e in r], like)
        return torch.stack(flat, dim=-1).reshape(*flat[0].shape, len(self.rows), len(self.rows[0]))


def sandwich(f: Matrix, p: Matrix) -> Matrix:
    r""":math:`F P F^\top` of a symmetric ``p``: the upper triangle computed, the lower mirrored."""
    fp = f.matmul(p)
    n = len(f.rows)
    upper = {
        (i, j): _sum(mul(a, b) for a, b in zip(fp.rows[i], f.rows[j], strict=True))
        for i in range(n)
        for j in range(i, n)
    }
    return Matrix([[upper[min(i, j), max(i, j)] for j in range(n)] for i in range(n)])
