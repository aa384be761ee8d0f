"""The table of loaded models: lookup by id, defaults per road type, readiness.

Model ids are looked up in this table only (never turned into paths), so no id can reach outside the
model store.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from mtpgo.models.calibration import Calibration
from mtpgo.service.batcher import Batcher
from mtpgo.service.errors import InvalidInput, ModelNotFound, ModelUnavailable, detail
from mtpgo.service.prepare import DATASET_ROAD, PreparedScene, SceneOutput
from mtpgo.service.schemas import ROAD_TYPES, HealthStatus, ModelInfo, ModelList, SkippedCheckpoint
from mtpgo.service.settings import Settings

__all__ = ["LoadedModel", "ModelRegistry", "SceneRunner"]

log = logging.getLogger(__name__)
SceneRunner = Callable[[list[PreparedScene]], list[SceneOutput]]


@dataclass
class LoadedModel:
    """A servable model.

    Its facts, the history length it reads, its batcher and the calibration that ``/predict`` applies to
    the batcher's raw outputs (``None``: none fitted).

    ``metrics_verified``: its metrics come from a sidecar whose sha256 matched the checkpoint (only
    those rank it for the default; a checkpoint's own claims do not).
    """

    info: ModelInfo
    steps: int
    batcher: Batcher[PreparedScene, SceneOutput]
    metrics_verified: bool = True
    calibration: Calibration | None = None
    context: str | None = None

    @property
    def id(self) -> str:
        """The model id."""
        return self.info.id


DEFAULT_ADE_MARGIN = 0.05  # an ONNX-served model within 5 % of the best test ADE is preferred


def _ade(model: LoadedModel) -> float:
    if not model.metrics_verified:
        return math.inf
    ade = model.info.metrics.get("ade", model.info.metrics.get("ADE", math.inf))
    return ade if math.isfinite(ade) else math.inf


def _rank(model: LoadedModel) -> tuple[float, int, str]:
    """Among equally good models: lowest test ADE, then the paper's default solver rk4, then the id."""
    return (_ade(model), model.info.solver != "rk4", model.id)


def _pick_default(candidates: list[LoadedModel]) -> LoadedModel:
    """Automatic default of one road type.

    The best test ADE, but an ONNX-served model whose ADE is within :data:`DEFAULT_ADE_MARGIN` of the
    best one beats a torch-served one (it answers several times faster); then :func:`_rank`. Models
    tested on sites their training never saw are preferred to models tested on their own training
    sites: the two ADEs do not compare.
    """
    unseen = [m for m in candidates if m.info.tested_on == "unseen sites" and math.isfinite(_ade(m))]
    candidates = unseen or candidates
    best = min(_ade(m) for m in candidates)
    close = [m for m in candidates if _ade(m) <= best * (1.0 + DEFAULT_ADE_MARGIN)]
    onnx = [m for m in close if m.info.backend == "onnx"]
    return min(onnx or candidates, key=_rank)


@dataclass
class ModelRegistry:
    """Loaded models and skipped checkpoints of one app.

    Args:
        settings: the app's settings (configured defaults).
        models: loaded models by id.
        skipped: checkpoints that could not be served.
        loading: True until the lifespan has loaded and warmed every model.
    """

    settings: Settings
    models: dict[str, LoadedModel] = field(default_factory=dict)
    skipped: list[SkippedCheckpoint] = field(default_factory=list)
    loading: bool = True

    def add(self, model: LoadedModel) -> None:
        """Register a loaded model (refresh the defaults with :meth:`finalize` afterwards)."""
        if model.id in self.models:
            raise ValueError(f"model id {model.id!r} loaded twice")
        self.models[model.id] = model

    def skip(self, checkpoint: str, reason: str) -> None:
        """Record a checkpoint that failed to load."""
        log.error("skipping checkpoint %s: %s", checkpoint, reason)
        short = reason.strip().splitlines()[0] if reason.strip() else "unknown error"
        short = short if len(short) <= 300 else short[:297] + "..."
        self.skipped.append(SkippedCheckpoint(checkpoint=checkpoint, reason=short))

    def default_id(self, road: str) -> str | None:
        """The default model id for a road type (configured, else the best loaded one), or ``None``."""
        configured = self.settings.default_model(road)
        if configured is not None:
            return configured if configured in self.models else None
        candidates = [m for m in self.models.values() if DATASET_ROAD[m.info.dataset] == road]
        return _pick_default(candidates).id if candidates else None

    def finalize(self) -> None:
        """Mark each model's ``default`` flag and end the loading phase."""
        defaults = {self.default_id(road) for road in ROAD_TYPES}
        for model in self.models.values():
            model.info = model.info.model_copy(update={"default": model.id in defaults})
        self.loading = False

    def problems(self) -> list[str]:
        """Why the service is not ready (empty when it is)."""
        if self.loading:
            return ["models are still loading"]
        out = []
        if not self.models:
            out.append(f"no model loaded from the model store ({len(self.skipped)} checkpoints skipped)")
        for road in ROAD_TYPES:
            configured = self.settings.default_model(road)
            if configured is not None and configured not in self.models:
                out.append(f"configured default {road} model {configured!r} is not loaded")
            elif self.models and self.default_id(road) is None:
                out.append(f"no model loaded for {road} scenes")
        return out

    def health(self) -> HealthStatus:
        """The readiness report."""
        problems = self.problems()
        return HealthStatus(
            status="not_ready" if problems else "ok",
            ready=not problems,
            reason="; ".join(problems) or None,
            models=len(self.models),
            skipped=len(self.skipped),
            roads={road: None if self.loading else self.default_id(road) for road in ROAD_TYPES},
            skipped_checkpoints=list(self.skipped),
        )

    def listing(self) -> ModelList:
        """Body of ``GET /models``."""
        return ModelList(
            models=[self.models[k].info for k in sorted(self.models)],
            defaults={road: self.default_id(road) for road in ROAD_TYPES},
            skipped=list(self.skipped),
        )

    def get(self, model_id: str) -> LoadedModel:
        """The model with this id; :class:`ModelNotFound` (404) listing the loaded ones otherwise."""
        model = self.models.get(model_id)
        if model is None:
            loaded = ", ".join(sorted(self.models)) or "none"
            raise ModelNotFound(f"unknown model {model_id!r}; loaded models: {loaded}")
        return model

    def resolve(self, model_id: str | None, road: str, loc: Iterable[str | int]) -> LoadedModel:
        """The model for a scene on ``road``: ``model_id`` if given, else the road's default.

        Raises:
            ModelNotFound: ``model_id`` is not loaded.
            ModelUnavailable: no id given and no default loaded for ``road`` (names the missing model).
            InvalidInput: the model serves another road type (path ``loc`` + ``road``).
        """
        if self.loading:
            raise ModelUnavailable("models are still loading")
        if model_id is None:
            model_id = self.default_id(road)
            if model_id is None:
                configured = self.settings.default_model(road)
                missing = (
                    f"default {road} model {configured!r}" if configured else f"a model for {road} scenes"
                )
                loaded = ", ".join(sorted(self.models)) or "none"
                raise ModelUnavailable(
                    f"no model to serve {road} scenes: {missing} is not loaded (loaded: {loaded})"
                )
        model = self.get(model_id)
        expected = DATASET_ROAD[model.info.dataset]
        if expected != road:
            message = f"model {model.id} serves {expected} scenes, the scene's road is {road}"
            raise InvalidInput(message, [detail((*loc, "road", "type"), message, "road_mismatch")])
        return model

    def start(self) -> None:
        """Start every model's inference thread."""
        for model in self.models.values():
            model.batcher.start()

    def stop(self) -> None:
        """Stop every model's inference thread."""
        for model in self.models.values():
            model.batcher.stop()
