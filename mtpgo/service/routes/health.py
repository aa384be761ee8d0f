"""``/health/live``, ``/health/ready`` and Prometheus ``/metrics``."""

from __future__ import annotations

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse

from mtpgo.service.deps import MetricsDep, RegistryDep
from mtpgo.service.metrics import CONTENT_TYPE_LATEST
from mtpgo.service.schemas import HealthStatus

__all__ = ["router"]

router = APIRouter(tags=["operations"])


@router.get("/health/live", response_model=HealthStatus, summary="Liveness: the process answers")
async def live(registry: RegistryDep) -> HealthStatus:
    """Always 200 while the process serves HTTP; ``ready`` tells whether models are loaded."""
    health = registry.health()
    return health.model_copy(update={"status": "ok"})


@router.get(
    "/health/ready",
    response_model=HealthStatus,
    summary="Readiness: models loaded and warmed up",
    responses={503: {"model": HealthStatus, "description": "Not ready; `reason` says why."}},
)
async def ready(registry: RegistryDep) -> JSONResponse:
    """200 once every model is loaded and warmed up, 503 with the reason before that or without models."""
    health = registry.health()
    return JSONResponse(health.model_dump(), status_code=200 if health.ready else 503)


@router.get("/metrics", summary="Prometheus metrics", response_class=Response)
async def metrics(metrics: MetricsDep, registry: RegistryDep) -> Response:
    """Request counts, queue and inference latency, batch sizes and queue depth (text format)."""
    for model in registry.models.values():
        metrics.queue_depth.labels(model.id).set(model.batcher.depth)
    return Response(metrics.render(), media_type=CONTENT_TYPE_LATEST)
