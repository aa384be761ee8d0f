"""Bodies of ``GET /models``, the health endpoints and every error answer (a mirror of the service's)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from mtpgo_client.types.prediction import Backend

__all__ = ["ErrorDetail", "ErrorResponse", "HealthStatus", "ModelInfo", "ModelList", "SkippedCheckpoint"]


class ModelInfo(BaseModel):
    """A loaded model."""

    model_config = ConfigDict(protected_namespaces=())

    id: str = Field(description="Model id, `<dataset>/<motion>-<solver>`.")
    dataset: str = Field(
        description="Training data set, a key of the server's data-set registry (`highd`, `round`)."
    )
    road: Literal["highway", "roundabout"] = Field(description="Road type the model serves.")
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
        default=None, description="The post-hoc calibration /predict applies (null: none fitted)."
    )
    uncertainty: dict[str, Any] | None = Field(
        default=None, description="Test-split uncertainty metrics, calibrated and uncalibrated."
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
        default_factory=dict, description="Per road type, the model serving its scenes by default."
    )
    skipped_checkpoints: list[SkippedCheckpoint] = Field(
        default_factory=list, description="The skipped checkpoints and why."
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
