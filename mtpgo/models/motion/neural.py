"""Neural-ODE motion models (paper section V-C): small MLP vector fields, one per input."""

from __future__ import annotations

import itertools
from typing import TYPE_CHECKING, ClassVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from typing_extensions import override

from mtpgo.models import native
from mtpgo.models.compiled import kernels_apply
from mtpgo.models.entries import Entry, Matrix, Vector
from mtpgo.models.motion._tensor import safe_atan2
from mtpgo.models.motion.base import MotionModel

if TYPE_CHECKING:
    from mtpgo.models.config import ModelConfig

__all__ = ["FirstOrderNODE", "NeuralODEModel", "ScalarMLP", "SecondOrderNODE"]


class ScalarMLP(nn.Module):
    r"""Scalar field :math:`g: \mathbb{R}^{d} \to \mathbb{R}`, ``layers`` hidden ELU layers.

    .. math::
        h_0 = z,\quad h_l = \mathrm{ELU}(W_l h_{l-1} + b_l),\quad g(z) = w^\top h_L + c

    :meth:`value_and_grad` also returns :math:`\partial g/\partial z` in closed form (reverse chain
    rule through the layers, with :math:`\mathrm{ELU}'(a) = e^{\min(a, 0)}`), as plain tensor
    operations that export to ONNX.

    Args:
        in_features: input size d.
        hidden: width of the hidden layers (default 16).
        layers: number of hidden layers (default 2).
    """

    def __init__(self, in_features: int, hidden: int = 16, layers: int = 2) -> None:
        super().__init__()
        sizes = [in_features] + [hidden] * layers
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(sizes))
        self.out = nn.Linear(sizes[-1], 1)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """PyTorch's default Linear initialisation."""
        for layer in [*self.hidden, self.out]:
            layer.reset_parameters()

    def forward(self, z: Tensor) -> Tensor:
        """(..., d) -> (...,)."""
        h = z
        for layer in self.hidden:
            h = F.elu(layer(h))
        out: Tensor = self.out(h)
        return out.squeeze(-1)

    def value_and_grad(self, z: Tensor, wrt: int) -> tuple[Tensor, Tensor]:
        """Value (...,) and gradient (..., wrt) with respect to the first ``wrt`` inputs of ``z`` (..., d).

        Where the compiled kernels apply, an MLP of two hidden layers takes the C++ kernel
        (:mod:`mtpgo.models.native`, the same formulas a block of rows at a time).
        """
        kernel = self._kernel(z)
        if kernel is not None:
            first, second = self.hidden
            assert isinstance(first, nn.Linear) and isinstance(second, nn.Linear)
            rows = z.reshape(-1, z.shape[-1])
            value, grad = kernel(
                rows,
                first.weight,
                first.bias,
                second.weight,
                second.bias,
                self.out.weight,
                self.out.bias,
                wrt,
            )
            return value.view(z.shape[:-1]), grad.view(*z.shape[:-1], wrt)
        h = z
        pre: list[Tensor] = []
        for layer in self.hidden:
            a = layer(h)
            pre.append(a)
            h = F.elu(a)
        value = self.out(h).squeeze(-1)
        grad = self.out.weight[0]  # dg/dh_L, (H,)
        for layer, a in zip(reversed(self.hidden), reversed(pre), strict=True):
            assert isinstance(layer, nn.Linear)
            grad = (grad * torch.exp(torch.clamp(a, max=0.0))) @ layer.weight  # ELU'(a) = exp(min(a, 0))
        return value, grad[..., :wrt]

    def _kernel(self, z: Tensor) -> native.FieldOp | None:
        if len(self.hidden) != 2 or z.device.type != "cpu" or z.dtype not in (torch.float32, torch.float64):
            return None
        # not under torch.func's transforms (the autodiff Jacobians' vmap and jacrev): the op has no
        # batching rule
        if torch._C._are_functorch_transforms_active():
            return None
        return native.field_op() if kernels_apply() else None


class NeuralODEModel(MotionModel):
    """Neural ODE whose learned fields :math:`f_1, f_2` read two states and one input each.

    Subclasses set ``field_states``, the states the fields read, which are also the states they drive.

    Args:
        bounds: input bounds, default 10 and 10 (network units).
        hidden: MLP width (default 16).
        layers: hidden layers per MLP (default 2).
        output_scale: output unit of the fields (``None``: ``default_output_scale``).
        relative: the fields drive the states relative to their t0 derivatives (only models that
            set ``relative_kinematics``; ``ModelConfig.input_offset``).
    """

    input_names = ("u1", "u2")
    default_bounds = (10.0, 10.0)
    field_states: ClassVar[tuple[int, int]]
    # Units of the field states as the MLPs read them: f(s) = g(s / field_scale, u), so that an MLP sees
    # inputs of order one (NODE1 reads positions of up to hundreds of metres; NODE2 reads velocities).
    field_scale: ClassVar[float] = 1.0
    # Units of what the fields output: f = output_scale * g, so that an MLP with O(1) outputs at
    # initialisation reaches the state derivatives the data need (NODE1: velocities of 10-40 m/s).
    default_output_scale: ClassVar[float] = 1.0
    # Kinematics (indices into mtpgo.scene.KINEMATICS) that a relative model adds to its fields:
    # f = k0 + output_scale * g, with k0 read at t0 and carried as the static parameters.
    relative_kinematics: ClassVar[tuple[int, int] | None] = None

    def __init__(
        self,
        bounds: tuple[float, float] | None = None,
        hidden: int = 16,
        layers: int = 2,
        output_scale: float | None = None,
        relative: bool = False,
    ) -> None:
        super().__init__(bounds)
        if relative and self.relative_kinematics is None:
            raise ValueError(f"{self.name} has no relative form")
        self.relative = relative
        self.f1 = ScalarMLP(3, hidden, layers)
        self.f2 = ScalarMLP(3, hidden, layers)
        self.output_scale = float(self.default_output_scale if output_scale is None else output_scale)
        if not self.output_scale > 0:
            raise ValueError(f"output_scale must be positive, got {output_scale!r}")

    @classmethod
    def from_config(cls, config: ModelConfig) -> MotionModel:
        """Bounds, ``node_output_scale`` and, with ``input_offset``, the relative form (if it has one)."""
        relative = config.input_offset and cls.relative_kinematics is not None
        return cls(config.input_bounds, output_scale=config.node_output_scale, relative=relative)

    def fields(self, read: Tensor, u: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """:math:`f_1, f_2` (...,) and their gradients (..., 2) at the field states ``read`` (..., 2)."""
        scale = self.field_scale
        lead = torch.broadcast_shapes(read.shape[:-1], u.shape[:-1])
        read = read.expand(*lead, 2)
        u = u.expand(*lead, 2)
        if scale != 1.0:
            read = read / scale
        v1, g1 = self.f1.value_and_grad(torch.cat([read, u[..., 0:1]], dim=-1), 2)
        v2, g2 = self.f2.value_and_grad(torch.cat([read, u[..., 1:2]], dim=-1), 2)
        if scale != 1.0:  # chain rule of the scaling
            g1, g2 = g1 / scale, g2 / scale
        if self.output_scale != 1.0:
            out = self.output_scale
            v1, v2, g1, g2 = out * v1, out * v2, out * g1, out * g2
        return v1, v2, g1, g2

    def _dense_fields(
        self, state: Tensor, u: Tensor, static: Tensor
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """:meth:`fields` at ``state`` (..., S), plus the relative model's t0 values."""
        i = self.field_states[0]
        v1, v2, g1, g2 = self.fields(state[..., i : i + 2], u)
        if self.relative:  # constants: the Jacobian is unchanged
            v1, v2 = v1 + static[..., 0], v2 + static[..., 1]
        return v1, v2, g1, g2

    @override
    def entries(
        self, state: Vector, u1: Tensor, u2: Tensor, static: tuple[Tensor, ...]
    ) -> tuple[Vector, Matrix]:
        """The fields drive the two ``field_states`` they read; the others integrate (NODE2's velocity)."""
        i, j = self.field_states
        v1, v2, g1, g2 = self.fields(torch.stack([state.at(i), state.at(j)], -1), torch.stack([u1, u2], -1))
        if self.relative:  # plus the t0 values (constants: the Jacobian is unchanged)
            v1, v2 = v1 + static[0], v2 + static[1]
        n = self.num_states
        f: list[Entry] = [*(state.at(k + 2) for k in range(n - 2)), v1, v2]  # NODE2: dx = vx, dy = vy
        rows: list[list[Entry]] = [[1.0 if c == r + 2 else 0.0 for c in range(n)] for r in range(n - 2)]
        for g in (g1, g2):
            rows.append([0.0] * (n - 2) + [g[..., 0], g[..., 1]])
        return Vector(f), Matrix(rows)

    def static_params(self, length: Tensor, width: Tensor, kin: Tensor | None = None) -> Tensor:
        """The t0 values the fields are relative to.

        (..., 0), or (..., 2) for a relative model (its t0 derivatives, ``relative_kinematics``).
        """
        if not self.relative or self.relative_kinematics is None:
            return super().static_params(length, width, kin)
        if kin is None:
            raise ValueError(f"{self.name} with t0-relative fields needs the t0 kinematics")
        return torch.stack([kin[..., i] for i in self.relative_kinematics], dim=-1)


class FirstOrderNODE(NeuralODEModel):
    r"""NODE1: learned first-order dynamics of the position.

    .. math::
        \dot x = f_1(x, y, u_1), \qquad \dot y = f_2(x, y, u_2)

    States ``x, y`` [m]; :math:`f_1, f_2` are :class:`ScalarMLP` fields (16 hidden, ELU) that read the
    positions in units of 50 m (highway agents lie up to 300 m from the target: keeps the MLPs' inputs
    O(1)) and output velocities in units of 10 m/s (``default_output_scale``: O(1) outputs reach highway
    speeds; see docs/library.md).

    Relative (``ModelConfig.input_offset``): :math:`\dot x = v_{x,0} + f_1, \ \dot y = v_{y,0} + f_2`
    with the t0 velocity as static parameters, so zero fields are constant velocity (a field of
    absolute highway speeds from positions and one input is the ill-conditioned problem of 1XI).
    """

    name = "node1"
    state_names = ("x", "y")
    input_states = ("x", "y")
    field_states = (0, 1)
    field_scale = 50.0
    default_output_scale = 10.0
    relative_kinematics = (2, 3)  # vx, vy

    @override
    def derivative_and_jacobian(self, state: Tensor, u: Tensor, static: Tensor) -> tuple[Tensor, Tensor]:
        # :meth:`entries` as (..., S) tensors, assembled in fewer exported nodes than its stacked entries
        v1, v2, g1, g2 = self._dense_fields(state, u, static)
        return torch.stack([v1, v2], dim=-1), torch.stack([g1, g2], dim=-2)

    @override
    def initial_state(self, kin: Tensor, static: Tensor) -> Tensor:
        return kin[..., :2]

    @override
    def kinematics(self, state: Tensor, static: Tensor) -> Tensor:
        """Positions; the rest 0 (velocity needs ``u``)."""
        return torch.cat([state, state.new_zeros((*state.shape[:-1], 5))], dim=-1)


class SecondOrderNODE(NeuralODEModel):
    r"""NODE2: integrator positions, learned velocity dynamics.

    .. math::
        \dot x = v_x, \quad \dot y = v_y, \quad
        \dot v_x = f_1(v_x, v_y, u_1), \quad \dot v_y = f_2(v_x, v_y, u_2)

    States ``x, y`` [m], ``vx, vy`` [m/s]; :math:`f_1, f_2` are :class:`ScalarMLP` fields.
    Relative (``ModelConfig.input_offset``): :math:`\dot v_x = a_{x,0} + f_1`, :math:`\dot v_y =
    a_{y,0} + f_2` with the t0 acceleration as static parameters, so zero fields are constant
    acceleration.
    """

    name = "node2"
    state_names = ("x", "y", "vx", "vy")
    input_states = ("vx", "vy")
    field_states = (2, 3)
    relative_kinematics = (4, 5)  # ax, ay
    has_velocity = True

    @override
    def derivative_and_jacobian(self, state: Tensor, u: Tensor, static: Tensor) -> tuple[Tensor, Tensor]:
        # :meth:`entries` as (..., S) tensors, assembled in fewer exported nodes than its stacked entries
        v1, v2, g1, g2 = self._dense_fields(state, u, static)
        vel = state[..., 2:4].expand(*v1.shape, 2)
        f = torch.cat([vel, torch.stack([v1, v2], dim=-1)], dim=-1)
        top = torch.eye(4, dtype=state.dtype, device=state.device)[2:].expand(*v1.shape, 2, 4)  # dx=vx, dy=vy
        bottom = torch.cat([g1.new_zeros((*v1.shape, 2, 2)), torch.stack([g1, g2], dim=-2)], dim=-1)
        return f, torch.cat([top, bottom], dim=-2)

    @override
    def initial_state(self, kin: Tensor, static: Tensor) -> Tensor:
        return kin[..., :4]

    @override
    def kinematics(self, state: Tensor, static: Tensor) -> Tensor:
        """Positions and velocities; ``ax = ay = 0`` (they need ``u``); ``psi`` the velocity direction."""
        zeros = state.new_zeros((*state.shape[:-1], 2))
        psi = safe_atan2(state[..., 3], state[..., 2]).unsqueeze(-1)
        return torch.cat([state, zeros, psi], dim=-1)
