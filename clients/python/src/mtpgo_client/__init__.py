"""Python client of the mtpgo trajectory prediction service.

::

    from mtpgo_client import Client, RoundaboutRoad, scene_from_arrays

    scene = scene_from_arrays(t, positions, road=RoundaboutRoad(type="roundabout", centre=(81.0, -47.0)),
                              lengths=4.6, widths=1.9)
    with Client() as client:                      # $MTPGO_BASE_URL or http://127.0.0.1:8000
        agent = client.predict(scene).scenes[0].agent(0)
        agent.means()                             # (M, 25, 2) mean positions [m]
"""

from mtpgo_client._client import AsyncClient, Client
from mtpgo_client._constants import DEFAULT_MAX_RETRIES, DEFAULT_TIMEOUT
from mtpgo_client._exceptions import (
    APIConnectionError,
    APIError,
    APIResponseValidationError,
    APIStatusError,
    APITimeoutError,
    BadRequestError,
    InternalServerError,
    MtpgoError,
    NotFoundError,
    RateLimitError,
    RequestTooLargeError,
    ServiceUnavailableError,
    UnprocessableEntityError,
)
from mtpgo_client._version import __version__
from mtpgo_client.arrays import scene_from_arrays
from mtpgo_client.types import (
    AgentInput,
    AgentPrediction,
    Component,
    ErrorDetail,
    ErrorResponse,
    HealthStatus,
    HighwayRoad,
    ModelInfo,
    ModelList,
    PredictOptions,
    PredictRequest,
    PredictResponse,
    RoundaboutRoad,
    SceneInput,
    ScenePrediction,
    SkippedCheckpoint,
    State,
    Timing,
)

__all__ = [
    "DEFAULT_MAX_RETRIES",
    "DEFAULT_TIMEOUT",
    "APIConnectionError",
    "APIError",
    "APIResponseValidationError",
    "APIStatusError",
    "APITimeoutError",
    "AgentInput",
    "AgentPrediction",
    "AsyncClient",
    "BadRequestError",
    "Client",
    "Component",
    "ErrorDetail",
    "ErrorResponse",
    "HealthStatus",
    "HighwayRoad",
    "InternalServerError",
    "ModelInfo",
    "ModelList",
    "MtpgoError",
    "NotFoundError",
    "PredictOptions",
    "PredictRequest",
    "PredictResponse",
    "RateLimitError",
    "RequestTooLargeError",
    "RoundaboutRoad",
    "SceneInput",
    "ScenePrediction",
    "ServiceUnavailableError",
    "SkippedCheckpoint",
    "State",
    "Timing",
    "UnprocessableEntityError",
    "__version__",
    "scene_from_arrays",
]
