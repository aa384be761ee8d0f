"""FastAPI dependencies as ``Annotated`` aliases (override :func:`get_registry` in tests).

They are ``async`` on purpose: FastAPI runs a plain ``def`` dependency in its thread pool, two thread
hand-offs per request for an attribute lookup.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from mtpgo.service.metrics import ServiceMetrics
from mtpgo.service.registry import ModelRegistry
from mtpgo.service.settings import Settings

__all__ = ["MetricsDep", "RegistryDep", "SettingsDep", "get_metrics", "get_registry", "get_settings"]


async def get_settings(request: Request) -> Settings:
    """The app's settings."""
    settings: Settings = request.app.state.settings
    return settings


async def get_registry(request: Request) -> ModelRegistry:
    """The app's table of loaded models."""
    registry: ModelRegistry = request.app.state.registry
    return registry


async def get_metrics(request: Request) -> ServiceMetrics:
    """The app's metrics."""
    metrics: ServiceMetrics = request.app.state.metrics
    return metrics


SettingsDep = Annotated[Settings, Depends(get_settings)]
RegistryDep = Annotated[ModelRegistry, Depends(get_registry)]
MetricsDep = Annotated[ServiceMetrics, Depends(get_metrics)]
