"""A fake predictor for route tests: constant-velocity mixtures, plus scripted failures and delays.

The fake extrapolates every agent at its t0 velocity in the *scene* frame (two components: straight
ahead, weight 0.7, and a 1 m lateral offset, weight 0.3). Mapped back by the service, the means must be
the constant-velocity extrapolation in the *client's* frame, which checks every frame transform
(translation, highway rotation, y-down mirror) without a trained model.

Scenes whose id starts with ``boom`` make the whole batch raise; ``hold`` makes the batch wait until
the test sets the runner's ``release`` event (for deadline and queue tests; ``started`` tells the test
that a batch left the queue); ``sleep:<seconds>`` makes it sleep first (slow inference).
"""

from __future__ import annotations

import asyncio
import threading
import time
from dataclasses import dataclass
from typing import Any

import httpx
import numpy as np
from fastapi import FastAPI

from mtpgo.models.config import ModelConfig
from mtpgo.scene import DT, HISTORY_STEPS, HORIZON_STEPS, default_context
from mtpgo.service.batcher import Batcher
from mtpgo.service.metrics import ServiceMetrics
from mtpgo.service.prepare import DATASET_ROAD, PreparedScene, SceneOutput
from mtpgo.service.registry import LoadedModel, ModelRegistry
from mtpgo.service.schemas import ModelInfo
from mtpgo.service.settings import Settings

WEIGHTS = (0.7, 0.3)
LATERAL = 1.0  # m, scene-frame y offset of the second component


class FakeRunner:
    """Constant-velocity "model" in the scene frame; counts the batches and scenes it ran."""

    backend = "torch"

    def __init__(self) -> None:
        self.batches: list[int] = []  # scenes per batch run
        self.ran: list[str | None] = []  # scene ids run
        self.lock = threading.Lock()
        self.started = threading.Event()  # set when the first batch starts (the queue gave it up)
        self.release = threading.Event()  # lets ``hold`` batches finish

    def __call__(self, scenes: list[PreparedScene]) -> list[SceneOutput]:
        with self.lock:
            self.batches.append(len(scenes))
            self.ran.extend(s.scene_id for s in scenes)
        self.started.set()
        if any(s.scene_id and s.scene_id.startswith("hold") for s in scenes):
            self.release.wait(10.0)
        for s in scenes:
            if s.scene_id and s.scene_id.startswith("sleep:"):
                time.sleep(float(s.scene_id.split(":")[1]))
        if any(s.scene_id and s.scene_id.startswith("boom") for s in scenes):
            raise RuntimeError("scripted failure")
        return [self._one(s) for s in scenes]

    @staticmethod
    def _one(scene: PreparedScene) -> SceneOutput:
        kin = scene.data.x[:, -1, :4].double().numpy()  # (n, 4) x, y, vx, vy at t0, scene frame
        n = len(kin)
        k = np.arange(1, HORIZON_STEPS + 1) * DT  # (H,)
        straight = kin[:, None, :2] + kin[:, None, 2:4] * k[None, :, None]  # (n, H, 2)
        mean = np.stack([straight, straight + np.array([0.0, LATERAL])], axis=1)  # (n, 2, H, 2)
        var = 0.1 * k[None, None, :, None, None] * np.eye(2)  # (1, 1, H, 2, 2)
        cov = np.broadcast_to(var + np.array([[0.0, 0.02], [0.02, 0.0]]), (n, 2, HORIZON_STEPS, 2, 2))
        pi = np.tile(np.array(WEIGHTS), (n, 1))
        return SceneOutput(pi.astype(np.float32), mean.astype(np.float32), cov.astype(np.float32))


def fake_info(model_id: str, **update: object) -> ModelInfo:
    """A plausible :class:`ModelInfo` for a fake model id ``<dataset>/<motion>-<solver>``."""
    dataset, rest = model_id.split("/")
    motion, solver = rest.split("-")
    info = ModelInfo(
        id=model_id,
        dataset=dataset,  # type: ignore[arg-type]
        road=DATASET_ROAD[dataset],  # type: ignore[arg-type]
        motion=motion,
        solver=solver,
        backend="torch",
        default=False,
        components=2,
        road_context=default_context(dataset),
        history_steps=HISTORY_STEPS[dataset],
        horizon_steps=HORIZON_STEPS,
        input_bounds={"ax": 8.0, "ay": 10.0},
        parameters=0,
        training={"data": "fake"},
        metrics={"ade": 1.0},
        checkpoint=f"{model_id.replace('/', '_')}.pt",
        sha256="0" * 64,
    )
    return info.model_copy(update=update)


def fake_registry(
    settings: Settings,
    metrics: ServiceMetrics,
    model_ids: tuple[str, ...] = ("highd/2xi-rk4", "round/2xi-rk4"),
) -> tuple[ModelRegistry, dict[str, FakeRunner]]:
    """A finalized registry of fake models (batchers not started) and their runners by id."""
    registry = ModelRegistry(settings)
    runners = {}
    for model_id in model_ids:
        runner = FakeRunner()
        batcher: Batcher[PreparedScene, SceneOutput] = Batcher(
            model_id,
            runner,
            max_agents=settings.max_batch_agents,
            max_delay_s=settings.max_batch_delay_ms / 1e3,
            queue_size=settings.queue_size,
            metrics=metrics,
            retry_after_s=settings.retry_after_s,
        )
        info = fake_info(model_id)
        registry.add(LoadedModel(info=info, steps=info.history_steps, batcher=batcher))
        runners[model_id] = runner
    registry.finalize()
    return registry, runners


@dataclass
class FakeService:
    """An app whose registry holds fake models (started), with helpers to call it in process."""

    app: FastAPI
    registry: ModelRegistry
    runners: dict[str, FakeRunner]
    settings: Settings

    async def arequest(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        transport = httpx.ASGITransport(app=self.app)
        async with httpx.AsyncClient(transport=transport, base_url="http://service") as client:
            return await client.request(method, path, **kwargs)

    def request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        return asyncio.run(self.arequest(method, path, **kwargs))

    def post(self, path: str, body: Any) -> httpx.Response:
        return self.request("POST", path, json=body)

    def get(self, path: str) -> httpx.Response:
        return self.request("GET", path)


# Real tiny checkpoints (random weights: wire tests need no training). One full-size model of each
# backend: round/2xi-ef exports to ONNX (Euler: the smallest learned rollout graph, ~30 s to export),
# highd/1xi-dopri5 is served by torch. Plus two checkpoints the service must skip.
STORE_MODELS: tuple[ModelConfig, ...] = (
    ModelConfig(dataset="round", motion="2xi", solver="ef", hidden=16, components=3),
    ModelConfig(dataset="highd", motion="1xi", solver="dopri5", hidden=16, components=3),
)
BAD_CHECKPOINTS = ("corrupt.pt", "incompatible/old-version.pt")


def checkpoint_name(model_id: str) -> str:
    return model_id.replace("/", "_") + ".pt"
