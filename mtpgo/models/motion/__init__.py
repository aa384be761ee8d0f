"""Differentially constrained motion models and their registry.

``MOTION_MODELS`` is the one table of models (names as in DESIGN.md section 5); tests and every
construction path go through it or :func:`build_motion_model`.
"""

from __future__ import annotations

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
    "NODE_ORIGINS",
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

# Where NODE1's fields measure positions from (ModelConfig.node_origin): the scene frame's origin (the
# paper's) or the agent's own t0 position.
NODE_ORIGINS: tuple[str, ...] = ("frame", "start")

LEARNED_MOTION_MODELS: dict[str, type[MotionModel]] = {
    name: cls for name, cls in MOTION_MODELS.items() if cls.learnable
}
# the network-free baselines (inputs ignored, process noise fitted on the training split)
BASELINE_MOTION_MODELS: dict[str, type[MotionModel]] = {
    name: cls for name, cls in MOTION_MODELS.items() if not cls.learnable
}


def build_motion_model(
    name: str,
    bounds: tuple[float, float] | None = None,
    output_scale: float | None = None,
    input_offset: bool = False,
    node_origin: str = "frame",
) -> MotionModel:
    """Build a motion model by registry name.

    Args:
        name: one of :data:`MOTION_MODELS` (``1xi 2xi 3xi cl ct uc st node1 node2 cv ca ctrv ctra``).
        bounds: symmetric input bounds ``(b1, b2)``; ``None`` takes the model's ``default_bounds``.
        output_scale: output unit of the neural ODEs' fields (``None``: the model's
            ``default_output_scale``); ignored by the other models.
        input_offset: ``ModelConfig.input_offset``; builds the relative form of a neural ODE that has
            one (NODE1, NODE2). The other models' offsets (``MotionModel.input_offset``) are added to
            the inputs by the predictor.
        node_origin: ``ModelConfig.node_origin``; ``"start"`` builds a neural ODE whose fields read
            positions (NODE1) with them measured from the t0 position; ignored by the others.

    Raises:
        ValueError: for an unknown name (the message lists the valid ones) or invalid bounds.
    """
    try:
        cls = MOTION_MODELS[name]
    except KeyError:
        raise ValueError(
            f"unknown motion model {name!r}; valid motion models: {', '.join(MOTION_MODELS)}"
        ) from None
    if issubclass(cls, NeuralODEModel):
        relative = input_offset and cls.relative_kinematics is not None
        from_start = node_origin == "start" and cls.start_origin
        return cls(bounds, output_scale=output_scale, relative=relative, from_start=from_start)
    return cls(bounds)
