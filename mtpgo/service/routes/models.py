"""``GET /models`` and ``GET /models/{id}``."""

from __future__ import annotations

from fastapi import APIRouter

from mtpgo.service.deps import RegistryDep
from mtpgo.service.schemas import ErrorResponse, ModelInfo, ModelList

__all__ = ["router"]

router = APIRouter(tags=["models"])


@router.get("/models", response_model=ModelList, summary="Loaded models")
async def list_models(registry: RegistryDep) -> ModelList:
    """Every loaded model with its facts, the default per road type, and the skipped checkpoints."""
    return registry.listing()


@router.get(
    "/models/{model_id:path}",
    response_model=ModelInfo,
    summary="One model",
    responses={404: {"model": ErrorResponse, "description": "No loaded model has this id."}},
)
async def get_model(model_id: str, registry: RegistryDep) -> ModelInfo:
    """The facts of one loaded model, e.g. ``/models/round/2xi-heun``."""
    return registry.get(model_id).info
