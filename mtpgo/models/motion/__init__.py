"""Differentially constrained motion models and their registry.

``MOTION_MODELS`` is the one table of models (names as in the paper); a new model is one subclass of
:class:`MotionModel` (its facts, equations, :meth:`MotionModel.from_config` and
:meth:`MotionModel.implied_inputs`) plus one row here. ``LEARNED_MOTION_MODELS`` and
``BASELINE_MOTION_MODELS`` are live views of it, and every list of models (CLI choices, the reproduce
grid, tests) derives from them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping

from mtpgo.models.motion.base import JACOBIANS, MotionModel
from mtpgo.models.motion.baselines import (
    ConstantAcceleration,
    ConstantTurnRate,
    ConstantVelocity,
    TurnRateAcceleration,
)
from mtpgo.models.motion.integrators import (
    DoubleIntegrator,
    IntegratorModel,
    SingleIntegrator,
    TripleIntegrator,
)
from mtpgo.models.motion.neural import FirstOrderNODE, NeuralODEModel, ScalarMLP, SecondOrderNODE
from mtpgo.models.motion.orientation import Curvature, Curvilinear, OrientationModel, SingleTrack, Unicycle

__all__ = [
    "BASELINE_MOTION_MODELS",
    "JACOBIANS",
    "LEARNED_MOTION_MODELS",
    "MOTION_MODELS",
    "ConstantAcceleration",
    "ConstantTurnRate",
    "ConstantVelocity",
    "Curvature",
    "Curvilinear",
    "DoubleIntegrator",
    "FirstOrderNODE",
    "IntegratorModel",
    "MotionModel",
    "NeuralODEModel",
    "OrientationModel",
    "ScalarMLP",
    "SecondOrderNODE",
    "SingleIntegrator",
    "SingleTrack",
    "TripleIntegrator",
    "TurnRateAcceleration",
    "Unicycle",
    "build_motion_model",
    "motion_model_class",
]

MOTION_MODELS: dict[str, type[MotionModel]] = {
    "1xi": SingleIntegrator,
    "2xi": DoubleIntegrator,
    "3xi": TripleIntegrator,
    "cl": Curvilinear,
    "ct": Curvature,
    "uc": Unicycle,
    "st": SingleTrack,
    "node1": FirstOrderNODE,
    "node2": SecondOrderNODE,
    "cv": ConstantVelocity,
    "ca": ConstantAcceleration,
    "ctrv": ConstantTurnRate,
    "ctra": TurnRateAcceleration,
}


class _RegistryView(Mapping[str, type[MotionModel]]):
    """The rows of :data:`MOTION_MODELS` whose class passes ``keep``, read at every access.

    So a row added to the table, such as a test's model, is in the view too.
    """

    def __init__(self, keep: Callable[[type[MotionModel]], bool]) -> None:
        self._keep = keep

    def __getitem__(self, name: str) -> type[MotionModel]:
        cls = MOTION_MODELS[name]
        if not self._keep(cls):
            raise KeyError(name)
        return cls

    def __iter__(self) -> Iterator[str]:
        return (name for name, cls in MOTION_MODELS.items() if self._keep(cls))

    def __len__(self) -> int:
        return sum(1 for _ in self)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({list(self)})"


LEARNED_MOTION_MODELS: Mapping[str, type[MotionModel]] = _RegistryView(lambda cls: cls.learnable)
BASELINE_MOTION_MODELS: Mapping[str, type[MotionModel]] = _RegistryView(lambda cls: not cls.learnable)


def motion_model_class(name: str) -> type[MotionModel]:
    """The registry row ``name``.

    Raises:
        ValueError: for an unknown name (the message lists the valid ones).
    """
    try:
        return MOTION_MODELS[name]
    except KeyError:
        raise ValueError(
            f"unknown motion model {name!r}; valid motion models: {', '.join(MOTION_MODELS)}"
        ) from None


def build_motion_model(
    name: str,
    bounds: tuple[float, float] | None = None,
    output_scale: float | None = None,
    input_offset: bool = False,
) -> MotionModel:
    """Build a motion model by registry name, through its :meth:`MotionModel.from_config`.

    Args:
        name: one of :data:`MOTION_MODELS`.
        bounds: symmetric input bounds ``(b1, b2)`` (``ModelConfig.input_bounds``); ``None`` takes the
            model's ``default_bounds``.
        output_scale: ``ModelConfig.node_output_scale``, the output unit of the neural ODEs' fields.
        input_offset: ``ModelConfig.input_offset``; builds the relative form of a neural ODE that has
            one. The other models' offsets (``MotionModel.input_offset``) are added to the inputs by
            the predictor.

    Raises:
        ValueError: for an unknown name (the message lists the valid ones) or invalid bounds.
    """
    from mtpgo.models.config import ModelConfig  # the config module imports this registry

    cls = motion_model_class(name)
    config = ModelConfig(
        motion=name, input_bounds=bounds, node_output_scale=output_scale, input_offset=input_offset
    )
    return cls.from_config(config)
