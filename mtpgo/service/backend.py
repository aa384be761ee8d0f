"""What the execution backends share: a runner maps prepared scenes to one :class:`SceneOutput` each.

Both runners feed the model's tensor-only rollout (:meth:`mtpgo.models.predictor.MTPGO.rollout`) with
the same graph batch (:func:`rollout_inputs`): the torch runner (:mod:`mtpgo.service.torch_backend`)
calls it directly, the ONNX runner (:mod:`mtpgo.service.onnx_backend`) runs its exported graph.
:func:`split` cuts the batch outputs back into scenes. Both return the raw mixture; :func:`calibrate_output`
applies a model's post-hoc calibration to one scene's output afterwards (per request, since a batch
mixes requests that may ask for the raw mixture), with the library's own function.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from numpy.typing import NDArray

from mtpgo.collate import collate, scene_index
from mtpgo.models.calibration import Calibration, apply_calibration
from mtpgo.service.prepare import PreparedScene, SceneOutput

__all__ = ["ROLLOUT_INPUTS", "ROLLOUT_OUTPUTS", "calibrate_output", "rollout_inputs", "split"]

ROLLOUT_INPUTS: tuple[str, ...] = ("x", "hist_mask", "batch", "length", "width")
ROLLOUT_OUTPUTS: tuple[str, ...] = ("pi", "mean", "cov")
_NODE_INPUTS = tuple(key for key in ROLLOUT_INPUTS if key != "batch")  # the scenes' own attributes


def rollout_inputs(scenes: Sequence[PreparedScene]) -> dict[str, torch.Tensor]:
    """One graph batch of ``scenes`` as the rollout's named inputs (:data:`ROLLOUT_INPUTS`).

    The project's one :func:`mtpgo.collate.collate` over the node attributes the rollout reads.

    Args:
        scenes: the prepared scenes.

    Returns:
        ``x`` (N, T, 9) float32, ``hist_mask`` (N, T) bool, ``batch`` (N,) int64, ``length``/``width``
        (N,) float32.
    """
    collated = collate([s.data for s in scenes], _NODE_INPUTS)
    return {key: scene_index(collated["ptr"]) if key == "batch" else collated[key] for key in ROLLOUT_INPUTS}


def split(
    scenes: Sequence[PreparedScene],
    pi: NDArray[np.floating],
    mean: NDArray[np.floating],
    cov: NDArray[np.floating],
) -> list[SceneOutput]:
    """Cut (N, ...) batch outputs into one :class:`SceneOutput` per scene (nodes in scene order)."""
    out, start = [], 0
    for scene in scenes:
        stop = start + scene.agents
        out.append(SceneOutput(pi[start:stop], mean[start:stop], cov[start:stop]))
        start = stop
    if start != len(pi):
        raise RuntimeError(f"batch outputs cover {len(pi)} agents, the scenes {start}")
    return out


def calibrate_output(output: SceneOutput, calibration: Calibration) -> SceneOutput:
    """``output`` with ``calibration`` applied; the means are shared, not copied.

    :func:`mtpgo.models.calibration.apply_calibration`, the function
    :meth:`mtpgo.models.predictor.MTPGO.predict` uses.
    """
    pi, cov = apply_calibration(calibration, torch.from_numpy(output.pi), torch.from_numpy(output.cov))
    return SceneOutput(pi.numpy(), output.mean, cov.numpy())
