"""The wire format of the prediction service: every request and response body, as pydantic v2 models.

This module is the single source of the service's JSON: the routes validate against it, the OpenAPI
document (``/openapi.json``, ``/docs``) is generated from it, and the client SDK mirrors it. Every field
carries a ``description`` (they become the API docs) and the request models carry a worked example.

Conventions on the wire:

- Units are SI: metres, seconds, metres per second (squared), radians.
- Positions are the centre of the vehicle in the *client's own* planar frame, metres. A scene says whether
  that frame's y axis points up (right-handed, the default: rounD's x east / y north) or down (image-like
  frames such as highD's native one); the service mirrors y on the way in and out. Highway scenes need
  x along the road, with the lane markings as y coordinates in the same frame. Predictions come back in
  the client's frame.
- ``heading`` is the yaw angle ``atan2(dy, dx)`` of the vehicle's nose in that frame.
- Times are the client's own time base (any offset); the prediction time ``t0`` of a scene is the last
  time stamp of its histories, and future step ``k`` (0-based) is at ``t0 + (k + 1) * 0.2`` s.
"""

from __future__ import annotations

import itertools
from typing import Annotated, Any, Final, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, WithJsonSchema, model_validator

from mtpgo.scene import AGENT_CLASSES
from mtpgo.service.wire_examples import EXAMPLE_REQUEST, EXAMPLE_RESPONSE

__all__ = [
    "AgentInput",
    "AgentPrediction",
    "Component",
    "ErrorDetail",
    "ErrorResponse",
    "HealthStatus",
    "HighwayRoadInput",
    "ModelInfo",
    "ModelList",
    "PredictOptions",
    "PredictRequest",
    "PredictResponse",
    "RoadContext",
    "RoundaboutRoadInput",
    "SceneInput",
    "ScenePrediction",
    "SkippedCheckpoint",
    "State",
    "Timing",
]

# Bounds every state must keep: given values by the field limits below, estimated ones
# (mtpgo.service.history) by the same figures.
MAX_SPEED: Final = 1e3  # m/s, per velocity component
MAX_ACCELERATION: Final = 1e3  # m/s^2, per acceleration component
MAX_COORDINATE: Final = 1e6  # m, positions, roundabout centre and lane markings
# Integer ids round-trip through every JSON parser within +-(2^53 - 1) (JavaScript's safe integers;
# also inside int64, where the encoder failed before, and exact in the OpenAPI document's floats).
ID_INT_RANGE: Final = (-(2**53 - 1), 2**53 - 1)


MAX_ID_LENGTH: Final = 200


def _check_agent_id(value: int | str) -> int | str:
    if isinstance(value, int):
        if not ID_INT_RANGE[0] <= value <= ID_INT_RANGE[1]:
            raise ValueError(
                f"integer agent ids must lie within {ID_INT_RANGE[0]} to {ID_INT_RANGE[1]} (+-(2^53 - 1))"
            )
        return value
    if not 1 <= len(value) <= MAX_ID_LENGTH:
        raise ValueError(f"string agent ids must have 1 to {MAX_ID_LENGTH} characters")
    try:
        value.encode("utf-8")
    except UnicodeEncodeError as exc:  # a lone surrogate ("\ud800") cannot be written back as JSON
        raise ValueError(f"agent id is not valid Unicode text ({exc.reason})") from None
    return value


_ID_DESCRIPTION = "Client's agent id (an integer within +-(2^53 - 1) or a non-empty string), echoed back."
AgentId = Annotated[
    int | str,
    AfterValidator(_check_agent_id),
    WithJsonSchema(
        {
            "anyOf": [
                {"type": "integer", "minimum": ID_INT_RANGE[0], "maximum": ID_INT_RANGE[1]},
                {"type": "string", "minLength": 1, "maxLength": MAX_ID_LENGTH},
            ],
            "description": _ID_DESCRIPTION,
        }
    ),
    Field(description=_ID_DESCRIPTION),
]
Backend = Literal["onnx", "torch"]
ROAD_TYPES: Final[tuple[str, ...]] = ("highway", "roundabout")
RoadType = Literal["highway", "roundabout"]


def _check_class(value: str) -> str:
    if value not in AGENT_CLASSES:
        raise ValueError(f"unknown agent class {value!r}; valid classes: {', '.join(AGENT_CLASSES)}")
    return value


AgentClass = Annotated[
    str,
    AfterValidator(_check_class),
    Field(description="Road-user class.", json_schema_extra={"enum": list(AGENT_CLASSES)}),
]


class _Wire(BaseModel):
    """Base of every wire model: finite floats only, unknown fields rejected."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


# ---------------------------------------------------------------------------------------------- requests


class State(_Wire):
    """One observed state of an agent."""

    t: float = Field(
        ge=-1e10,
        le=1e10,
        description="Time stamp [s] in the client's time base; strictly increasing, uniform.",
    )
    x: float = Field(
        ge=-MAX_COORDINATE,
        le=MAX_COORDINATE,
        description="Position x [m] of the vehicle centre in the client's frame.",
    )
    y: float = Field(
        ge=-MAX_COORDINATE,
        le=MAX_COORDINATE,
        description="Position y [m] of the vehicle centre in the client's frame.",
    )
    vx: float | None = Field(
        default=None,
        ge=-MAX_SPEED,
        le=MAX_SPEED,
        description="Velocity x [m/s]; estimated from positions when omitted (within the same bounds).",
    )
    vy: float | None = Field(
        default=None,
        ge=-MAX_SPEED,
        le=MAX_SPEED,
        description="Velocity y [m/s]; estimated from positions when omitted (within the same bounds).",
    )
    ax: float | None = Field(
        default=None,
        ge=-MAX_ACCELERATION,
        le=MAX_ACCELERATION,
        description="Acceleration x [m/s^2]; estimated from velocities when omitted (same bounds).",
    )
    ay: float | None = Field(
        default=None,
        ge=-MAX_ACCELERATION,
        le=MAX_ACCELERATION,
        description="Acceleration y [m/s^2]; estimated from velocities when omitted (same bounds).",
    )
    heading: float | None = Field(
        default=None,
        ge=-1e3,
        le=1e3,
        description="Yaw [rad], atan2 convention in the client's frame; from the velocity direction when "
        "omitted (held over standstill).",
    )


class AgentInput(_Wire):
    """One agent of a scene with its recent history."""

    id: AgentId
    agent_class: AgentClass = Field(default="car", alias="class")
    length: float = Field(gt=0.0, le=50.0, description="Vehicle length [m].")
    width: float = Field(gt=0.0, le=10.0, description="Vehicle width [m].")
    history: list[State] = Field(
        min_length=1,
        description="Observed states, oldest first, at 0.2 s or a finer uniform rate (25 Hz, 10 Hz, ...), "
        "resampled to 0.2 s by the service. The last state must be at the scene's prediction time. "
        "Only the last 2 s (highway) or 3 s (roundabout) feed the model.",
    )

    model_config = ConfigDict(populate_by_name=True)


Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE, le=MAX_COORDINATE)]
MAX_RING_RADIUS: Final = 500.0  # m, the largest roundabout ring a scene may describe
MAX_MARKINGS: Final = 32  # lane markings of one carriageway at most

# Narrowest lane a highway road context may describe [m]: narrower gaps are typing errors, and
# near-equal markings make the lane-centre feature divide by almost zero.
MIN_LANE_WIDTH: Final = 0.5


# The road wire models are HighwayRoad and RoundaboutRoad on the wire (OpenAPI component, title, SDK
# class); their Python names end in Input, like AgentInput and SceneInput, to keep them apart from the
# library's geometry classes of the same names (mtpgo.data.features), which the service builds from them.
# pydantic names a component after the class's __qualname__, and the docstrings are the API docs.


class HighwayRoadInput(_Wire):
    """Road context of a highway scene (the highD layout)."""

    __qualname__ = "HighwayRoad"
    model_config = ConfigDict(title="HighwayRoad")

    type: Literal["highway"] = Field(description="Road type tag.")
    lane_markings: list[Coordinate] = Field(
        min_length=2,
        max_length=MAX_MARKINGS,
        description="y coordinates [m] of every lane marking of the carriageway the target drives on, "
        "in the client's frame, both road edges included (k + 1 markings for k lanes, any order, at least "
        "0.5 m apart).",
    )
    driving_direction: Literal[1, 2] = Field(
        description="highD driving direction of the target: 1 = travelling toward -x (the upper road of a "
        "highD image), 2 = toward +x."
    )

    @model_validator(mode="after")
    def _separated_markings(self) -> HighwayRoadInput:
        ys = sorted(self.lane_markings)
        gap = min(b - a for a, b in itertools.pairwise(ys))
        if not gap >= MIN_LANE_WIDTH:  # also rejects repeated markings
            raise ValueError(
                f"lane_markings must be at least {MIN_LANE_WIDTH:g} m apart (lanes are the gaps between "
                f"them), got {self.lane_markings}"
            )
        return self


class RoundaboutRoadInput(_Wire):
    """Road context of a roundabout scene (the rounD layout)."""

    __qualname__ = "RoundaboutRoad"
    model_config = ConfigDict(title="RoundaboutRoad")

    type: Literal["roundabout"] = Field(description="Road type tag.")
    centre: tuple[Coordinate, Coordinate] = Field(
        description="Roundabout centre [x, y] in metres, client's frame."
    )
    inner_radius: float | None = Field(
        default=None,
        ge=0.0,
        le=MAX_RING_RADIUS,
        description="Radius [m] of the ring's inner edge (the central island). Models in the `ring` road "
        "context need the ring; without it, it is estimated from the agents that circle the centre and the "
        "scene's prediction lists `ring` under `estimated`.",
    )
    outer_radius: float | None = Field(
        default=None,
        gt=0.0,
        le=MAX_RING_RADIUS,
        description="Radius [m] of the ring's outer edge; given together with `inner_radius`.",
    )

    @model_validator(mode="after")
    def _ring(self) -> RoundaboutRoadInput:
        if (self.inner_radius is None) != (self.outer_radius is None):
            raise ValueError("inner_radius and outer_radius go together: give both or neither")
        inner, outer = self.inner_radius, self.outer_radius
        if inner is not None and outer is not None and not inner < outer:
            raise ValueError(f"inner_radius ({inner}) must be smaller than outer_radius ({outer})")
        return self


RoadContext = Annotated[
    HighwayRoadInput | RoundaboutRoadInput,
    Field(discriminator="type", description="Road context the features need; `type` selects the layout."),
]


class SceneInput(_Wire):
    """One traffic scene: every agent's history plus the road context."""

    id: str | None = Field(default=None, max_length=200, description="Client's scene id, echoed back.")
    road: RoadContext
    y_axis: Literal["up", "down"] = Field(
        default="up",
        description="Direction of the y axis of the client's frame: `up` (right-handed, x east / y north) "
        "or `down` (image frames such as highD's native one, x right / y down).",
    )
    agents: list[AgentInput] = Field(min_length=1, description="Agents of the scene, distinct ids.")
    target: AgentId | None = Field(
        default=None,
        description="Agent whose position at t0 anchors the model's scene frame (default: the first "
        "agent). Every agent is predicted regardless.",
    )
    model: str | None = Field(
        default=None, description="Model id for this scene; overrides the request's `model`.", max_length=200
    )


class PredictOptions(_Wire):
    """What to return."""

    agents: list[AgentId] | None = Field(
        default=None, description="Ids of the agents to return (default: every agent of every scene)."
    )
    components: int | None = Field(
        default=None,
        ge=1,
        description="Return only the k mixture components of largest weight, renormalised to sum to 1 "
        "(default: all of the model's components; values above that return them all).",
    )
    covariances: bool = Field(default=True, description="Include the 2x2 position covariances.")
    decimals: int = Field(default=6, ge=0, le=12, description="Decimal places of every returned number.")
    calibrated: bool = Field(
        default=True,
        description="Apply the model's post-hoc calibration (per-step covariance scale and size exponent, "
        "weight temperature); "
        "false returns the raw mixture the network outputs, to compare. The means are the same either way.",
    )


class PredictRequest(_Wire):
    """Body of ``POST /predict``."""

    model_config = ConfigDict(json_schema_extra={"examples": [EXAMPLE_REQUEST]})

    scenes: list[SceneInput] = Field(
        min_length=1,
        description="Scenes to predict (a body that is a single scene object is accepted as a list of one).",
    )
    model: str | None = Field(
        default=None,
        max_length=200,
        description="Model id, `<dataset>/<motion>-<solver>` (see `GET /models`); default: the service's "
        "default model for each scene's road type.",
    )
    options: PredictOptions = Field(default_factory=lambda: PredictOptions(), description="Output options.")

    @model_validator(mode="before")
    @classmethod
    def _wrap_single_scene(cls, data: Any) -> Any:
        if isinstance(data, dict) and "agents" in data and "scenes" not in data:
            return {"scenes": [data]}
        return data


# --------------------------------------------------------------------------------------------- responses


class Timing(BaseModel):
    """Where the time went, in milliseconds (also sent as the ``Server-Timing`` header)."""

    queue_ms: float = Field(description="Time waiting for the model's inference thread.")
    inference_ms: float = Field(description="Time of the graph batch this work ran in.")
    total_ms: float = Field(description="Wall time from request arrival to response.")
    batch_size: int = Field(description="Agents in the graph batch (requests merged by the batcher).")
    batch_scenes: int = Field(description="Scenes in the graph batch.")


class Component(BaseModel):
    """One Gaussian component of an agent's predicted mixture."""

    weight: float = Field(ge=-1e10, le=1e10, description="Mixture weight (constant over the horizon).")
    means: list[list[float]] = Field(description="Mean positions [m], 25 x [x, y], client's frame.")
    covariances: list[list[list[float]]] | None = Field(
        default=None,
        description="Position covariances [m^2], 25 x 2 x 2, client's frame (null when not requested).",
    )


class AgentPrediction(BaseModel):
    """The predicted mixture of one agent, components by decreasing weight."""

    id: AgentId
    components: list[Component] = Field(description="Mixture components, largest weight first.")


class ScenePrediction(BaseModel):
    """Predictions for one scene."""

    id: str | None = Field(default=None, description="The scene id the client sent.")
    model: str = Field(description="Id of the model that produced the prediction.")
    backend: Backend = Field(description="Runtime that executed it.")
    t0: float = Field(description="Prediction time [s], client's time base.")
    timestamps: list[float] = Field(description="Time [s] of each of the 25 future steps, client's base.")
    agents: list[AgentPrediction] = Field(description="One entry per returned agent, in request order.")
    calibrated: bool = Field(
        default=False,
        description="Whether a fitted calibration was applied (false: asked for the raw mixture, or the "
        "model has none).",
    )
    estimated: list[str] = Field(
        default_factory=list,
        description="Road geometry the model needed that the scene did not give, estimated from the "
        "agents' histories instead (`ring`: the roundabout's inner and outer radius).",
    )
    timing: Timing


class PredictResponse(BaseModel):
    """Body of a successful ``POST /predict``."""

    model_config = ConfigDict(json_schema_extra={"examples": [EXAMPLE_RESPONSE]})

    scenes: list[ScenePrediction] = Field(description="One entry per requested scene, in request order.")
    timing: Timing = Field(description="Request timing: max queue and inference over its scenes.")


class ModelInfo(BaseModel):
    """A loaded model."""

    model_config = ConfigDict(protected_namespaces=())

    id: str = Field(description="Model id, `<dataset>/<motion>-<solver>`.")
    dataset: str = Field(
        description="Training data set, a key of the server's data-set registry (`highd`, `round`)."
    )
    road: RoadType = Field(description="Road type the model serves.")
    motion: str = Field(description="Motion-model name, a key of the server's motion-model registry.")
    solver: str = Field(description="ODE-solver name, a key of the server's solver registry.")
    backend: Backend = Field(description="Runtime serving it: onnx when its rollout exports, else torch.")
    default: bool = Field(description="Whether it is the default model for its road type.")
    components: int = Field(description="Mixture components M.")
    road_context: str = Field(
        description="Road context of its features: `lanes` (highway), `centre` (the paper's roundabout "
        "features about the centre) or `ring` (about the ring: needs or estimates the ring radii)."
    )
    history_steps: int = Field(description="History steps at 0.2 s the model reads.")
    horizon_steps: int = Field(description="Predicted steps at 0.2 s.")
    input_bounds: dict[str, float] = Field(description="Symmetric clamp of each motion-model input.")
    parameters: int = Field(description="Trainable parameter count.")
    training: dict[str, Any] = Field(description="Training data and run facts from the checkpoint.")
    metrics: dict[str, float] = Field(description="Test metrics from the checkpoint (ADE, FDE, ...).")
    tested_on: Literal["unseen sites", "own sites"] = Field(
        default="own sites",
        description="What `metrics` were measured on: `unseen sites` (sites that training never saw) or "
        "`own sites` (held-out recordings of the training sites).",
    )
    checkpoint: str = Field(description="Checkpoint file name inside the model store.")
    sha256: str = Field(description="SHA-256 of the checkpoint file.")
    calibration: dict[str, Any] | None = Field(
        default=None,
        description="The post-hoc calibration /predict applies: method, temperature, cov_scale, "
        "size_exponent and ref_log_det per step, what it was fitted on and coverage before/after "
        "(null: none fitted).",
    )
    uncertainty: dict[str, Any] | None = Field(
        default=None,
        description="Test-split uncertainty metrics from the checkpoint, calibrated and uncalibrated: "
        "HPD/top-component coverage, minADE/minFDE_k, Brier-minFDE, mode ECE (null: not measured).",
    )


class SkippedCheckpoint(BaseModel):
    """A checkpoint of the store that could not be served."""

    checkpoint: str = Field(description="File name inside the model store.")
    reason: str = Field(description="Why it was skipped.")


class ModelList(BaseModel):
    """Body of ``GET /models``."""

    models: list[ModelInfo] = Field(description="Loaded models, sorted by id.")
    defaults: dict[str, str | None] = Field(description="Default model id per road type (null: none).")
    skipped: list[SkippedCheckpoint] = Field(description="Checkpoints that failed to load.")


class HealthStatus(BaseModel):
    """Body of the health endpoints."""

    status: Literal["ok", "not_ready"] = Field(description="`ok` when the probe passes.")
    ready: bool = Field(description="Models loaded and warmed up.")
    reason: str | None = Field(default=None, description="Why the service is not ready.")
    models: int = Field(default=0, description="Models loaded.")
    skipped: int = Field(default=0, description="Checkpoints skipped.")
    roads: dict[str, str | None] = Field(
        default_factory=dict,
        description="Per road type, the model serving its scenes by default (null: none; not ready).",
    )
    skipped_checkpoints: list[SkippedCheckpoint] = Field(
        default_factory=list, description="The skipped checkpoints and why (paths relative to the store)."
    )


class ErrorDetail(BaseModel):
    """One problem with the request."""

    path: str = Field(description="JSON path of the offending field, e.g. `scenes[0].agents[1].history`.")
    message: str = Field(description="What is wrong.")
    type: str = Field(description="Machine-readable kind of problem.")


class ErrorResponse(BaseModel):
    """Body of every 4xx/5xx answer."""

    code: str = Field(description="Error code, e.g. `validation_error`, `model_not_found`, `queue_full`.")
    message: str = Field(description="Human-readable summary.")
    errors: list[ErrorDetail] = Field(default_factory=list, description="Per-field problems.")
