"""The model configuration: every choice that defines an MTP-GO model, JSON-serialisable.

A :class:`ModelConfig` is the only input of :func:`mtpgo.models.build.build_model` and is stored in every
checkpoint, so a model is rebuilt from its checkpoint alone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Final

from mtpgo.datasets import DATASET_SPECS, LiveMapping
from mtpgo.models.motion import JACOBIANS, MOTION_MODELS
from mtpgo.models.solvers import SOLVERS
from mtpgo.scene import DT, FEATURE_DIM, HORIZON_STEPS, dataset_spec, default_context

__all__ = ["DEFAULT_FEATURE_SCALE", "ModelConfig"]

# Fixed divisors applied to the node features before the network sees them, in FEATURES order
# (x, y [m], vx, vy [m/s], ax, ay [m/s^2], psi [rad], then the two road features). They bring raw SI
# features to order one so that the tanh/sigmoid gates of the graph-GRU do not saturate at init.
# Keyed by road context (mtpgo.scene.ROAD_CONTEXTS); each data set's row (DatasetSpec.feature_scale)
# holds them, this is the live union of the rows.
DEFAULT_FEATURE_SCALE: Final[LiveMapping[str, tuple[float, ...]]] = LiveMapping(
    lambda: {c: v for spec in DATASET_SPECS.values() for c, v in spec.feature_scale.items()}
)

_SolverOption = float | int | str | bool
# the values ``gnn`` may hold: the GAT+ implementation a config was written for (one model either way)
_GNN_VALUES: Final = ("dense", "pyg")
# a removed field that configs written while it existed name; only its "frame" value is readable
_REMOVED_ORIGIN: Final = "node_origin"


def _check_choice(kind: str, value: str, valid: tuple[str, ...] | list[str]) -> None:
    if value not in valid:
        raise ValueError(f"unknown {kind} {value!r}; valid: {', '.join(valid)}")


@dataclass(frozen=True)
class ModelConfig:
    """Hyper-parameters of one MTP-GO model (network, motion model, solver, EKF).

    Args:
        dataset: ``"highd"`` or ``"round"``; sets the feature layout and the default history length.
        motion: motion-model name, a key of :data:`mtpgo.models.motion.MOTION_MODELS`.
        solver: ODE solver name, one of :data:`mtpgo.models.solvers.SOLVERS`.
        hidden: hidden size of the graph-GRU encoder and decoder (paper: 64).
        gnn_layers: GAT+ layers in each of the two GNNs of a graph-GRU cell (paper: 1).
        heads: attention heads of every GAT+ layer (averaged, paper: 1).
        components: mixture components ``M`` (paper: 8). Forced to 1 for the baselines.
        history_steps: encoder steps ``T``; ``None`` takes :data:`mtpgo.scene.HISTORY_STEPS`.
        horizon: predicted steps ``H`` (25 = 5 s).
        dt: sample period and explicit solver step [s].
        input_bounds: symmetric bounds ``(u1_max, u2_max)`` of the motion-model inputs; ``None`` takes
            the motion model's default.
        jacobian: EKF Jacobian of the discrete step, ``"closed"`` (closed form through the solver's
            stages) or ``"autodiff"`` (reference, by automatic differentiation).
        bandwidth: initial edge-weight bandwidth [m] of every GAT+ layer, ``w = exp(-(d / bw)^2)``.
        baseline_noise: process-noise standard deviations ``(sigma1, sigma2)`` of the constant ``Q``
            used by the network-free baselines (``cv``, ``ca``, ``ctrv``, ``ctra``; units of their noise
            inputs).
        dropout: dropout probability inside the decoder (training only).
        feature_scale: divisors of the ``FEATURE_DIM`` node features; ``None`` takes
            :data:`DEFAULT_FEATURE_SCALE` of the road context.
        solver_options: keyword options of :func:`mtpgo.models.solvers.get_solver` (e.g. ``rtol``).
        gnn: a stored config's record of the GAT+ implementation it was trained with, ``"dense"`` or
            ``"pyg"`` (PyG's GATv2Conv, an implementation since removed; checkpoints written before
            the field existed read as ``"pyg"``, :func:`mtpgo.models.build.with_legacy_defaults`). It
            selects nothing: both name the same layer with the same parameters and state_dict, and
            every model runs the one dense implementation (:class:`mtpgo.models.network.GATPlus`).
            Kept so that stored configs read; new configs write ``"dense"``.
        scale_inputs: the decoder's input units are in multiples of the bounds: u = HardTanh_b(b * z)
            for the network output z, so every motion model starts from the same output scale (1XI's
            inputs are velocities of ~10 m/s, ST's steering angles of ~0.1 rad): the same function
            class, better conditioned (measured in docs/library.md). ``False`` feeds z itself, as
            checkpoints written before the field existed do (:func:`mtpgo.models.build.with_legacy_defaults`).
        node_output_scale: output unit of the neural ODEs' MLP fields, f = s * g (``None``: the motion
            model's ``default_output_scale``, 10 m/s for NODE1's velocities, 1 for NODE2); checkpoints
            written before the field existed read as 1 (their fields output raw units).
        input_offset: the decoder predicts the inputs relative to those the t0 state implies,
            u = HardTanh_b(u0 + b * z) (``u0 + z`` without ``scale_inputs``), for the motion models
            whose inputs are themselves kinematic quantities (``MotionModel.input_offset``: 1XI's
            velocity, 2XI's acceleration, the orientation models' acceleration along the heading and
            CL's across it; u0 = 0 for 3XI's jerk), and the neural ODEs' fields relative
            to the t0 derivative they drive (NODE1 dx/dt = v0 + f(x, u), NODE2 dv/dt = a0 + f(v, u)).
            z = 0 (zero fields) is the model's "keep what you are doing" instead of "stop": a velocity
            model on a highway otherwise has to output 30 m/s to 0.1 %. A deviation from the paper's
            parametrisation; checkpoints written before the field existed read as ``False``
            (:func:`mtpgo.models.build.with_legacy_defaults`).
        context: road context of the node features (:data:`mtpgo.scene.DATASET_CONTEXTS`): the
            cache the model is trained on decides it; ``None`` is the data set's paper context
            (``lanes``, ``centre``), as checkpoints written before the field existed read.

    Stored configs may name ``node_origin`` (a removed field): ``"frame"``, what every model does, is
    accepted and dropped by :meth:`from_dict`; any other value is an error.
    """

    dataset: str = "round"
    motion: str = "2xi"
    solver: str = "rk4"
    hidden: int = 64
    gnn_layers: int = 1
    heads: int = 1
    components: int = 8
    history_steps: int | None = None
    horizon: int = HORIZON_STEPS
    dt: float = DT
    input_bounds: tuple[float, float] | None = None
    jacobian: str = "closed"
    bandwidth: float = 20.0
    baseline_noise: tuple[float, float] = (1.0, 1.0)
    dropout: float = 0.0
    feature_scale: tuple[float, ...] | None = None
    solver_options: Mapping[str, _SolverOption] = field(default_factory=dict)
    gnn: str = "dense"
    scale_inputs: bool = True
    node_output_scale: float | None = None
    input_offset: bool = True
    context: str | None = None

    def __post_init__(self) -> None:
        default_context(self.dataset, self.context)  # also checks the dataset
        _check_choice("motion model", self.motion, list(MOTION_MODELS))
        _check_choice("solver", self.solver, SOLVERS)
        _check_choice("jacobian", self.jacobian, JACOBIANS)
        _check_choice("gnn", self.gnn, _GNN_VALUES)
        for name in ("hidden", "gnn_layers", "heads", "components", "horizon"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.history_steps is not None and self.history_steps < 1:
            raise ValueError(f"history_steps must be positive or None, got {self.history_steps!r}")
        for name in ("dt", "bandwidth"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {self.dropout!r}")
        if self.input_bounds is not None:
            bounds = _pair("input_bounds", self.input_bounds, allow_zero=True)
            object.__setattr__(self, "input_bounds", bounds)
        object.__setattr__(
            self, "baseline_noise", _pair("baseline_noise", self.baseline_noise, allow_zero=False)
        )
        if self.feature_scale is not None:
            scale = tuple(float(v) for v in self.feature_scale)
            if len(scale) != FEATURE_DIM or not all(v > 0 for v in scale):
                raise ValueError(f"feature_scale must be {FEATURE_DIM} positive numbers, got {scale!r}")
            object.__setattr__(self, "feature_scale", scale)
        if self.node_output_scale is not None:
            value = float(self.node_output_scale)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"node_output_scale must be a positive number or None, got {value!r}")
            object.__setattr__(self, "node_output_scale", value)
        object.__setattr__(self, "solver_options", dict(self.solver_options))
        if not self.learnable:
            object.__setattr__(self, "components", 1)

    @property
    def learnable(self) -> bool:
        """Whether the model has a network (False for the baselines ``cv``, ``ca``, ``ctrv``, ``ctra``)."""
        return bool(MOTION_MODELS[self.motion].learnable)

    @property
    def num_history(self) -> int:
        """The encoder length ``T`` actually used."""
        if self.history_steps is not None:
            return self.history_steps
        return dataset_spec(self.dataset).history_steps

    @property
    def scale(self) -> tuple[float, ...]:
        """The feature divisors actually used."""
        return (
            self.feature_scale
            if self.feature_scale is not None
            else dataset_spec(self.dataset).feature_scale[self.road_context]
        )

    @property
    def reads_context(self) -> str | None:
        """The road context whose features the model reads; ``None`` for the baselines (they read none)."""
        return self.road_context if self.learnable else None

    @property
    def road_context(self) -> str:
        """The road context actually used (``context``, else the data set's paper context)."""
        return default_context(self.dataset, self.context)

    @property
    def model_id(self) -> str:
        """The stable model id ``<dataset>/<motion>-<solver>``."""
        return f"{self.dataset}/{self.motion}-{self.solver}"

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dict (tuples become lists)."""
        out = asdict(self)
        for key, value in out.items():
            if isinstance(value, tuple):
                out[key] = list(value)
        out["solver_options"] = dict(self.solver_options)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError`` listing the valid ones."""
        kwargs = dict(data)
        origin = kwargs.pop(_REMOVED_ORIGIN, "frame")
        if origin != "frame":
            raise ValueError(
                f"{_REMOVED_ORIGIN} {origin!r} is no longer supported; NODE1's fields read "
                "scene-frame positions (node_origin 'frame', the only value accepted)"
            )
        valid = [f.name for f in fields(cls)]
        unknown = sorted(set(kwargs) - set(valid))
        if unknown:
            raise ValueError(f"unknown ModelConfig keys {unknown}; valid: {', '.join(valid)}")
        for key in ("input_bounds", "baseline_noise", "feature_scale"):
            if kwargs.get(key) is not None:
                kwargs[key] = tuple(kwargs[key])
        return cls(**kwargs)


def _pair(name: str, value: tuple[float, float] | list[float], allow_zero: bool) -> tuple[float, float]:
    pair = tuple(float(v) for v in value)
    if len(pair) != 2 or not all(math.isfinite(v) and (v >= 0 if allow_zero else v > 0) for v in pair):
        kind = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name} must be two {kind} numbers, got {value!r}")
    return pair[0], pair[1]
