"""The torch backend: eager execution of a model's rollout (:mod:`mtpgo.service.backend` has the rest)."""

from __future__ import annotations

from typing import ClassVar, Literal

import torch

from mtpgo.models.predictor import MTPGO
from mtpgo.service.backend import rollout_inputs, split
from mtpgo.service.prepare import PreparedScene, SceneOutput

__all__ = ["TorchRunner"]


class TorchRunner:
    """Eager torch execution of a model (any solver, including the adaptive ones).

    Args:
        model: the model, in eval mode.
    """

    backend: ClassVar[Literal["torch"]] = "torch"

    def __init__(self, model: MTPGO) -> None:
        self.model = model.eval()

    def __repr__(self) -> str:
        return f"TorchRunner({self.model.config.model_id!r})"

    def __call__(self, scenes: list[PreparedScene]) -> list[SceneOutput]:
        """Run one graph batch."""
        inputs = rollout_inputs(scenes)
        with torch.no_grad():  # not inference_mode: torch.func Jacobians (jacobian="autodiff") need autograd
            pred = self.model.rollout(
                inputs["x"], inputs["hist_mask"], inputs["batch"], inputs["length"], inputs["width"]
            )
        return split(scenes, pred.pi.numpy(), pred.mean.numpy(), pred.cov.numpy())
