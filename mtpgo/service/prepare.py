r"""Wire scenes -> model scenes, and model outputs -> wire predictions.

The only place where request schemas become tensors: :func:`prepare_scene` validates one
:class:`~mtpgo.service.schemas.SceneInput`, resamples its histories (:mod:`mtpgo.service.history`),
mirrors a y-down client frame into the world frame and calls :func:`mtpgo.data.build_scene`, the same
path that preprocesses training data. :func:`agent_predictions` maps a model's scene-frame mixture back:

.. math::
    \mu_{client} = M (R\,\mu_{scene} + o), \qquad \Sigma_{client} = M R \Sigma_{scene} R^T M^T,
    \qquad M = \mathrm{diag}(1, \pm 1)

with the scene frame's rotation ``R`` (the identity, the highway flip -I or the ``ring`` context's
rotation) and origin ``o`` (:class:`mtpgo.data.SceneFrame`) and ``M`` the y
mirror of a y-down client frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from torch_geometric.data import Data

from mtpgo.data import AgentHistory, Road, SceneFrame, build_scene
from mtpgo.datasets import LiveMapping, per_dataset
from mtpgo.scene import DT, dataset_spec
from mtpgo.service.errors import InvalidInput, detail
from mtpgo.service.history import resample_histories, resample_history
from mtpgo.service.schemas import AgentId, ErrorDetail, PredictOptions, SceneInput

__all__ = [
    "DATASET_ROAD",
    "PreparedScene",
    "SceneOutput",
    "agent_predictions",
    "future_times",
    "prepare_scene",
]

# the wire road type of each data set (its road class's)
DATASET_ROAD: LiveMapping[str, str] = per_dataset(lambda d: d.road_type)
FloatArray = NDArray[np.floating]


@dataclass(frozen=True)
class SceneOutput:
    """A model's mixture for the ``n`` agents of one scene, in the scene frame.

    Args:
        pi: (n, M) mixture weights (sum to 1 over M).
        mean: (n, M, H, 2) mean positions [m].
        cov: (n, M, H, 2, 2) position covariances [m^2].
    """

    pi: FloatArray
    mean: FloatArray
    cov: FloatArray

    def finite(self) -> bool:
        """Whether every weight, mean and covariance is finite."""
        return bool(
            np.isfinite(self.pi).all() and np.isfinite(self.mean).all() and np.isfinite(self.cov).all()
        )


@dataclass(frozen=True)
class PreparedScene:
    """One scene ready for a model, with what is needed to map its prediction back to the client."""

    data: Data
    frame: SceneFrame
    y_sign: float
    t0: float
    agent_ids: list[AgentId]
    scene_id: str | None
    estimated: tuple[str, ...] = ()

    @property
    def agents(self) -> int:
        """Number of agents (graph nodes)."""
        return len(self.agent_ids)


def _road(scene: SceneInput, dataset: str, y_sign: float) -> Road:
    """The scene's wire road as the data set's road class, in the (y-up) world frame."""
    road_class = dataset_spec(dataset).road
    if scene.road.type != road_class.wire_type:
        raise ValueError(f"dataset {dataset!r} needs a {road_class.wire_type} road, got {scene.road.type}")
    return road_class.from_json(scene.road.model_dump(exclude={"type"}), y_sign)


def prepare_scene(
    scene: SceneInput, index: int, dataset: str, steps: int, context: str | None = None
) -> PreparedScene:
    """Validate and convert scene ``index`` of a request.

    For a model of ``dataset`` reading ``steps`` in road ``context`` (``None``: the data set's paper
    context).

    Raises:
        InvalidInput: every problem found in the scene, each with its JSON path.
    """
    loc = ("scenes", index)
    problems: list[ErrorDetail] = []
    ids = [a.id for a in scene.agents]
    seen: set[tuple[str, AgentId]] = set()
    for j, agent_id in enumerate(ids):
        key = (type(agent_id).__name__, agent_id)
        if key in seen:
            problems.append(
                detail((*loc, "agents", j, "id"), f"duplicate agent id {agent_id!r}", "duplicate_id")
            )
        seen.add(key)
    target = 0
    if scene.target is not None:
        if scene.target not in ids:
            problems.append(
                detail((*loc, "target"), f"target {scene.target!r} is not an agent", "unknown_agent")
            )
        else:
            target = ids.index(scene.target)
    if problems:
        raise InvalidInput(problems[0].message, problems)

    y_sign = -1.0 if scene.y_axis == "down" else 1.0
    road = _road(scene, dataset, y_sign)
    fallback = road.fallback_heading
    t0 = max(a.history[-1].t for a in scene.agents)
    histories: list[AgentHistory] = []
    shared = resample_histories(
        [a.history for a in scene.agents], t0, steps, y_sign=y_sign, fallback_heading=fallback
    )
    for j, agent in enumerate(scene.agents):
        if shared is not None:  # every agent at the same time stamps: resampled at once
            histories.append(AgentHistory(*shared[j], agent.length, agent.width, agent.agent_class, j))
            continue
        try:
            states, present = resample_history(
                agent.history,
                t0,
                steps,
                y_sign=y_sign,
                fallback_heading=fallback,
                loc=(*loc, "agents", j, "history"),
            )
        except InvalidInput as exc:  # name the agent: paths give only its index
            problems.extend(
                e.model_copy(update={"message": f"agent {agent.id!r}: {e.message}"}) for e in exc.errors
            )
            continue
        histories.append(AgentHistory(states, present, agent.length, agent.width, agent.agent_class, j))
    if problems:
        raise InvalidInput(problems[0].message, problems)
    # what the context needs and the client left out (a roundabout's ring), from the present history steps
    road, estimated = road.completed(
        road.check_context(context), np.concatenate([h.states[h.present] for h in histories])
    )
    data, frame = build_scene(histories, road, dataset, target, context=context, history_steps=steps)
    return PreparedScene(data, frame, y_sign, t0, ids, scene.id, estimated)


def future_times(t0: float, steps: int, decimals: int) -> list[float]:
    """Client time stamps of the future steps (25 for every shipped model): ``t0 + (k + 1) DT``."""
    return [round(t0 + DT * (k + 1), decimals) for k in range(steps)]


def agent_predictions(
    prepared: PreparedScene, output: SceneOutput, options: PredictOptions, wanted: set[AgentId] | None
) -> list[dict[str, Any]]:
    """The wire predictions of one scene's agents (``wanted`` ids only, if given), in request order.

    Each is an :class:`~mtpgo.service.schemas.AgentPrediction` as a plain dict whose ``means`` and
    ``covariances`` are float64 arrays rounded to ``options.decimals`` (float64 first: float32 values
    would print as 30.000999450683594), for the route to encode with orjson: no Python float per
    value, which the pydantic models' nested lists would cost.
    """
    frame = prepared.frame
    mirror = np.array([1.0, prepared.y_sign])
    decimals = options.decimals
    # C order: orjson writes only C-contiguous arrays (rounding keeps a runner's memory layout)
    mean = np.ascontiguousarray(
        np.round(frame.to_world(np.asarray(output.mean, dtype=np.float64)) * mirror, decimals) + 0.0
    )
    cov = np.ascontiguousarray(
        np.round(
            frame.cov_to_world(np.asarray(output.cov, dtype=np.float64)) * np.outer(mirror, mirror), decimals
        )
        + 0.0  # no negative zeros in the JSON (a rotated frame rounds -1e-9 to -0.0)
    )
    pi = np.asarray(output.pi, dtype=np.float64)
    components = pi.shape[1] if options.components is None else min(options.components, pi.shape[1])
    result = []
    for i, agent_id in enumerate(prepared.agent_ids):
        if wanted is not None and agent_id not in wanted:
            continue
        order = np.argsort(-pi[i], kind="stable")[:components]
        weights = pi[i, order] / pi[i, order].sum()
        parts = [
            {
                "weight": round(float(w), decimals),
                "means": mean[i, j],
                "covariances": cov[i, j] if options.covariances else None,
            }
            for w, j in zip(weights, order, strict=True)
        ]
        result.append({"id": agent_id, "components": parts})
    return result
