"""Typed request and response bodies of the mtpgo service (a mirror of its OpenAPI schema)."""

from mtpgo_client.types.prediction import (
    AgentPrediction,
    Backend,
    Component,
    PredictResponse,
    ScenePrediction,
    Timing,
)
from mtpgo_client.types.scene import (
    AgentClass,
    AgentId,
    AgentInput,
    HighwayRoad,
    PredictOptions,
    PredictRequest,
    RoadContext,
    RoundaboutRoad,
    SceneInput,
    State,
)
from mtpgo_client.types.service import (
    ErrorDetail,
    ErrorResponse,
    HealthStatus,
    ModelInfo,
    ModelList,
    SkippedCheckpoint,
)

__all__ = [
    "AgentClass",
    "AgentId",
    "AgentInput",
    "AgentPrediction",
    "Backend",
    "Component",
    "ErrorDetail",
    "ErrorResponse",
    "HealthStatus",
    "HighwayRoad",
    "ModelInfo",
    "ModelList",
    "PredictOptions",
    "PredictRequest",
    "PredictResponse",
    "RoadContext",
    "RoundaboutRoad",
    "SceneInput",
    "ScenePrediction",
    "SkippedCheckpoint",
    "State",
    "Timing",
]
