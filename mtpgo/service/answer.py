"""``POST /predict`` behind the route: limits, model resolution, preparation, batching, answer.

Scenes of one request are grouped by model; each group is one work item of that model's batcher, and
the groups run concurrently. Request timing takes the maximum queue and inference time over its groups.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import defaultdict
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson

from mtpgo.scene import DT
from mtpgo.service.backend import calibrate_output
from mtpgo.service.batcher import BatchResult
from mtpgo.service.errors import InvalidInput, NonFinitePrediction, PayloadTooLarge, detail
from mtpgo.service.prepare import PreparedScene, SceneOutput, agent_predictions, future_times, prepare_scene
from mtpgo.service.registry import LoadedModel, ModelRegistry
from mtpgo.service.schemas import (
    MAX_SPEED,
    AgentId,
    ErrorDetail,
    PredictRequest,
    Timing,
)
from mtpgo.service.settings import Settings

__all__ = ["Answer", "check_limits", "run_predict"]

log = logging.getLogger(__name__)


def check_limits(request: PredictRequest, settings: Settings) -> None:
    """:class:`PayloadTooLarge` (413) for a request over the size limits.

    Too many scenes, agents per scene or per request, or states per history.
    """
    problems: list[ErrorDetail] = []
    if len(request.scenes) > settings.max_scenes:
        message = f"{len(request.scenes)} scenes, at most {settings.max_scenes} per request"
        problems.append(detail(("scenes",), message, "too_many_scenes"))
    total = sum(len(scene.agents) for scene in request.scenes)
    if total > settings.max_request_agents:
        message = f"{total} agents in all scenes, at most {settings.max_request_agents} per request"
        problems.append(detail(("scenes",), message, "too_many_agents"))
    for i, scene in enumerate(request.scenes):
        if len(scene.agents) > settings.max_agents:
            message = f"{len(scene.agents)} agents, at most {settings.max_agents} per scene"
            problems.append(detail(("scenes", i, "agents"), message, "too_many_agents"))
        for j, agent in enumerate(scene.agents):
            if len(agent.history) > settings.max_history:
                message = f"{len(agent.history)} states, at most {settings.max_history} per history"
                problems.append(detail(("scenes", i, "agents", j, "history"), message, "history_too_long"))
    if problems:
        raise PayloadTooLarge(problems[0].message, problems)


def _wanted(request: PredictRequest) -> set[AgentId] | None:
    ids = request.options.agents
    if ids is None:
        return None
    known = {a.id for scene in request.scenes for a in scene.agents}
    unknown = [
        detail(("options", "agents", k), f"agent {agent_id!r} is in no scene", "unknown_agent")
        for k, agent_id in enumerate(ids)
        if agent_id not in known
    ]
    if unknown:
        raise InvalidInput(unknown[0].message, unknown)
    return set(ids)


def _prepare(
    request: PredictRequest, registry: ModelRegistry
) -> tuple[list[tuple[LoadedModel, PreparedScene]], dict[str, list[int]]]:
    """Resolve each scene's model and build its tensors; every scene problem in one 422."""
    problems: list[ErrorDetail] = []
    prepared: list[tuple[LoadedModel, PreparedScene]] = []
    groups: dict[str, list[int]] = defaultdict(list)
    for i, scene in enumerate(request.scenes):
        road = scene.road.type
        loc = ("scenes", i)
        try:
            model = registry.resolve(scene.model or request.model, road, loc)
            ready = prepare_scene(scene, i, model.info.dataset, model.steps, model.context)
        except InvalidInput as exc:
            problems.extend(exc.errors)
            continue
        groups[model.id].append(len(prepared))
        prepared.append((model, ready))
    if problems:
        raise InvalidInput(problems[0].message, problems)
    return prepared, groups


@dataclass(frozen=True)
class Answer:
    """The answer to a predict request and its timing.

    The :class:`~mtpgo.service.schemas.PredictResponse` body as plain data (agents' means and
    covariances as numpy arrays, see :func:`~mtpgo.service.prepare.agent_predictions`; :meth:`json`
    encodes it).
    """

    body: dict[str, Any]
    timing: Timing

    def json(self) -> bytes:
        """The body as JSON (orjson writes the arrays without building Python lists)."""
        return orjson.dumps(self.body, option=orjson.OPT_SERIALIZE_NUMPY)


async def run_predict(
    request: PredictRequest, registry: ModelRegistry, settings: Settings, arrived: float
) -> Answer:
    """Answer one predict request (``arrived``: ``time.perf_counter()`` at arrival).

    Raises:
        ServiceError: the first error of any stage (400-level input problems before anything is
            queued; 503/504/500 from the batchers).
    """
    check_limits(request, settings)
    wanted = _wanted(request)
    prepared, groups = _prepare(request, registry)
    deadline = arrived + settings.request_timeout_s
    models = {m.id: m for m, _ in prepared}
    tasks = {
        model_id: asyncio.ensure_future(
            models[model_id].batcher.submit(
                [prepared[k][1] for k in idx], sum(prepared[k][1].agents for k in idx), deadline
            )
        )
        for model_id, idx in groups.items()
    }
    try:
        results: dict[str, BatchResult[SceneOutput]] = {}
        for model_id, task in tasks.items():
            results[model_id] = await task
    except BaseException:  # an error, or the client left: nothing of this request is worth computing
        for task in tasks.values():
            task.cancel()
        raise
    outputs: dict[int, tuple[SceneOutput, BatchResult[SceneOutput]]] = {}
    for model_id, idx in groups.items():
        for k, out in zip(idx, results[model_id].outputs, strict=True):
            outputs[k] = (out, results[model_id])
    total_ms = (time.perf_counter() - arrived) * 1e3
    options = request.options
    scenes = []
    for k, (model, scene) in enumerate(prepared):
        out, batch = outputs[k]
        calibration = model.calibration if options.calibrated else None
        if calibration is not None:
            out = calibrate_output(out, calibration)
        _check_output(model.id, k, scene, out)
        scenes.append(
            {
                "id": scene.scene_id,
                "model": model.id,
                "backend": model.info.backend,
                "t0": scene.t0,
                "timestamps": future_times(scene.t0, out.mean.shape[2], options.decimals),
                "agents": agent_predictions(scene, out, options, wanted),
                "calibrated": calibration is not None,
                "estimated": list(scene.estimated),
                "timing": _timing(batch, total_ms).model_dump(),
            }
        )
    longest = max(results.values(), key=lambda r: r.queue_s + r.inference_s)
    timing = _timing(longest, (time.perf_counter() - arrived) * 1e3)
    timing.queue_ms = round(max(r.queue_s for r in results.values()) * 1e3, 3)
    timing.inference_ms = round(max(r.inference_s for r in results.values()) * 1e3, 3)
    return Answer({"scenes": scenes, "timing": timing.model_dump()}, timing)


def _check_output(model_id: str, k: int, scene: PreparedScene, out: SceneOutput) -> None:
    """Check that the output is finite and physically reachable.

    A finite output (else a model fault, 500) whose means stay within what any agent can reach at
    :data:`~mtpgo.service.schemas.MAX_SPEED` (else inputs the model cannot take, 422).
    """
    if not out.finite():
        message = f"model {model_id} gave a non-finite prediction for scene {k}"
        log.error("%s (model fault: valid input, NaN or infinite output)", message)
        raise NonFinitePrediction(message)
    start = scene.data.x[:, -1, :2].double().numpy()  # (n, 2) scene-frame positions at t0
    reach = MAX_SPEED * DT * out.mean.shape[2]
    moved = np.abs(np.asarray(out.mean, dtype=np.float64) - start[:, None, None, :]).max(axis=(1, 2, 3))
    far = np.flatnonzero(moved > reach)
    if far.size:
        agent = scene.agent_ids[int(far[0])]
        message = (
            f"model {model_id} predicted agent {agent!r} {moved[far[0]]:.3g} m away within "
            f"{DT * out.mean.shape[2]:g} s (more than {reach:g} m at {MAX_SPEED:g} m/s): its history is "
            "beyond what the model takes"
        )
        raise InvalidInput(
            message, [detail(("scenes", k, "agents", int(far[0])), message, "prediction_out_of_range")]
        )


def _timing(batch: BatchResult[SceneOutput], total_ms: float) -> Timing:
    return Timing(
        queue_ms=round(batch.queue_s * 1e3, 3),
        inference_ms=round(batch.inference_s * 1e3, 3),
        total_ms=round(total_ms, 3),
        batch_size=batch.batch_agents,
        batch_scenes=batch.batch_scenes,
    )
