"""The app factory: :func:`create_app` wires settings, metrics, the model table, routes and errors.

The lifespan loads the model store in a worker thread while the server already answers
``/health/live`` (and ``/health/ready`` with 503 "models are still loading"); the models' inference
threads start once each model is loaded and warmed up. On shutdown the threads finish their running
batch, answer the waiting requests with 503 and stop.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import os
from collections.abc import AsyncIterator

import torch
from fastapi import FastAPI

from mtpgo import __version__
from mtpgo.models.compiled import COMPILE_ENV
from mtpgo.service.errors import install_error_handlers
from mtpgo.service.metrics import ServiceMetrics
from mtpgo.service.middleware import BodyLimitMiddleware, MethodsMiddleware, RequestMetricsMiddleware
from mtpgo.service.registry import ModelRegistry
from mtpgo.service.routes import health, models, predict, viewer
from mtpgo.service.settings import Settings
from mtpgo.service.store import load_store

__all__ = ["create_app"]

log = logging.getLogger(__name__)

DESCRIPTION = """Probabilistic multi-agent trajectory prediction (MTP-GO with differentially constrained
motion models). Post the recent history of every agent of a highway or roundabout scene to `/predict`
and get, per agent, a Gaussian mixture over its positions for the next 5 s in your own frame and time
base. `/models` lists the loaded models (`<dataset>/<motion>-<solver>`)."""


async def _load(app: FastAPI) -> None:
    registry: ModelRegistry = app.state.registry
    try:
        await asyncio.to_thread(load_store, registry, app.state.settings, app.state.metrics)
    except Exception:  # the store walk itself failed: serve nothing, say why in /health/ready
        log.exception("loading the model store failed")
        registry.skip(str(app.state.settings.model_store), "the model store could not be read")
        registry.finalize()
    # Everything loaded so far (torch, the models, ONNX sessions: ~400k objects) lives as long as the
    # process: keep it out of the collector's scans, or each full collection, triggered by the objects
    # requests allocate, walks all of it (docs/benchmarks.md).
    gc.collect()
    gc.freeze()
    registry.start()
    health = registry.health()
    log.info(
        "service %s: %s", "ready" if health.ready else "NOT ready", health.reason or f"{health.models} models"
    )


@contextlib.asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
    torch.set_num_threads(app.state.settings.threads)
    loading = asyncio.create_task(_load(app))
    app.state.loading = loading
    try:
        yield
    finally:
        if not loading.done():
            log.info("shutdown while loading: waiting for the current checkpoint")
            await asyncio.shield(loading)
        app.state.registry.stop()


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the service app (models load in its lifespan).

    Args:
        settings: the configuration; default: read from ``MTPGO_*`` environment variables.
    """
    settings = settings or Settings()
    os.environ[COMPILE_ENV] = "1" if settings.compile else "0"  # process-wide: read by every kernel call
    metrics = ServiceMetrics()
    app = FastAPI(
        title="mtpgo prediction service",
        version=__version__,
        description=DESCRIPTION,
        lifespan=_lifespan,
    )
    app.state.settings = settings
    app.state.metrics = metrics
    app.state.registry = ModelRegistry(settings)
    install_error_handlers(app)
    app.add_middleware(MethodsMiddleware, routes=app.router.routes)
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    app.add_middleware(RequestMetricsMiddleware, metrics=metrics)  # outermost: sees every answer
    for router in (predict.router, models.router, health.router, viewer.router):
        app.include_router(router)
    return app
