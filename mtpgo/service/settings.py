"""Service settings, read from ``MTPGO_*`` environment variables (one :class:`Settings` object)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from mtpgo.paths import DEFAULT_STORE

__all__ = ["Settings"]


class Settings(BaseSettings):
    """Everything the service can be tuned by; each field is also the env var ``MTPGO_<NAME>``.

    Example: ``MTPGO_MODEL_STORE=/srv/models MTPGO_MAX_BATCH_DELAY_MS=2 mtpgo serve``.
    """

    model_config = SettingsConfigDict(env_prefix="MTPGO_", extra="ignore", protected_namespaces=())

    model_store: Path = Field(
        default=DEFAULT_STORE,
        description="Directory of checkpoints (`*.pt` with a sidecar `*.json`), searched recursively.",
    )
    cache_dir: Path | None = Field(
        default=None,
        description="Where exported ONNX graphs are cached, keyed by checkpoint hash "
        "(default: `<model_store>/.onnx-cache`, or a new private temporary directory when the store is "
        "read-only).",
    )
    default_highway_model: str | None = Field(
        default=None,
        description="Model id used for highway scenes without one (default: the best loaded highD model).",
    )
    default_roundabout_model: str | None = Field(
        default=None,
        description="Model id used for roundabout scenes without one (default: the best loaded rounD model).",
    )
    backend: Literal["onnx", "torch"] = Field(
        default="onnx",
        description="Preferred runtime: `onnx` serves every exportable model with ONNX Runtime (the others "
        "with torch); `torch` serves all of them with torch.",
    )
    compile: bool = Field(
        default=False,
        description="Compile the torch backend's rollout steps with `torch.compile` (the library's "
        "`MTPGO_COMPILE` switch). Off by default: each model compiles on its first requests, for seconds "
        "to minutes, past request deadlines.",
    )
    max_batch_agents: int = Field(
        default=192,
        ge=1,
        description="Agents per graph batch at most (on a CPU the cost per scene stops falling at about "
        "16 scenes of 9 agents: larger batches only add latency).",
    )
    max_batch_delay_ms: float = Field(
        default=0.0,
        ge=0.0,
        description="How long a batch waits for more requests after its first one (0: none; requests "
        "that arrive while a batch runs are merged into the next one anyway).",
    )
    queue_size: int = Field(
        default=256, ge=1, description="Pending work items per model before new ones get 503."
    )
    max_body_bytes: int = Field(default=8 * 1024 * 1024, ge=1024, description="Largest request body.")
    max_scenes: int = Field(default=64, ge=1, description="Scenes per request at most.")
    max_agents: int = Field(default=64, ge=1, description="Agents per scene at most.")
    max_request_agents: int = Field(
        default=512,
        ge=1,
        description="Agents per request at most, all scenes together (run in graph batches of at most "
        "`max_batch_agents`; see docs/service-limits.md for the memory each costs).",
    )
    max_solver_evals: int = Field(
        default=20_000,
        ge=1,
        description="Vector-field evaluations an adaptive solver (dopri5, adams) may spend on one graph "
        "batch (a normal 25-step rollout needs about 150-600).",
    )
    max_batch_seconds: float = Field(
        default=30.0, gt=0.0, description="Wall time of one graph batch after which its solver gives up."
    )
    release_memory_agents: int = Field(
        default=128,
        ge=1,
        description="After a graph batch of this many agents, freed memory is returned to the system.",
    )
    max_history: int = Field(default=400, ge=1, description="States per agent history at most.")
    threads: int = Field(default=1, ge=1, description="Intra-op threads of each runner (torch and ORT).")
    request_timeout_s: float = Field(
        default=10.0, gt=0.0, description="Deadline of a request; later answers are 504."
    )
    warmup: bool = Field(default=True, description="Run each model once before reporting ready.")
    export_workers: int = Field(
        default=0,
        ge=0,
        description="Processes that export missing ONNX graphs in parallel at start-up "
        "(0: one per CPU core; 1: export one after another in the service process).",
    )
    retry_after_s: int = Field(default=1, ge=0, description="`Retry-After` of 503 answers [s].")
    # HTTP limits, applied by `mtpgo serve` (mtpgo.service.server)
    max_header_bytes: int = Field(
        default=16 * 1024, ge=1024, description="Largest request line plus headers [bytes]; more: 431."
    )
    header_timeout_s: float = Field(
        default=10.0, gt=0.0, description="Time a connection has to send a complete request head [s]."
    )
    body_timeout_s: float = Field(
        default=30.0, gt=0.0, description="Time a request has to send its complete body [s]."
    )
    keep_alive_s: int = Field(
        default=20,
        ge=1,
        description="Idle kept-alive connections close after it [s]; longer than the idle expiry of "
        "client pools (httpx 5 s, aiohttp 15 s), so that a client never reuses a connection the server "
        "is closing.",
    )
    limit_concurrency: int = Field(
        default=512,
        ge=1,
        description="Open connections (or running requests) beyond which new requests get 503.",
    )
    backlog: int = Field(default=512, ge=1, description="Listen backlog: connections waiting for accept.")

    def default_model(self, road: str) -> str | None:
        """The configured default model id for a road type: the field ``default_<road>_model``."""
        name = f"default_{road}_model"
        if name not in type(self).model_fields:
            fields = [f for f in type(self).model_fields if f.startswith("default_") and f.endswith("_model")]
            roads = [f.removeprefix("default_").removesuffix("_model") for f in fields]
            raise ValueError(f"unknown road type {road!r}; valid: {', '.join(roads)}")
        value: str | None = getattr(self, name)
        return value
