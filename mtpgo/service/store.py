"""Loading the model store: every checkpoint becomes a warmed-up :class:`LoadedModel`, or a skip.

The store is a directory searched recursively for ``*.pt`` checkpoints written by
:func:`mtpgo.models.build.save_checkpoint`. For each one, :func:`load_model`:

1. rebuilds the model with :func:`mtpgo.models.build.load_checkpoint` (config and weights from the file);
2. picks the backend: ONNX Runtime when the settings prefer it and the rollout exports
   (:func:`mtpgo.service.onnx_backend.exportable`), else torch; a failed export falls back to torch;
3. runs one prediction through the whole service path (warm-up) before the model counts as loaded.

A checkpoint that fails any step is recorded in the registry's ``skipped`` list with the reason; the
others still serve. ONNX graphs are cached in ``Settings.cache_dir`` (default ``<store>/.onnx-cache``,
a temporary directory if the store is read-only), keyed by the checkpoint's SHA-256; before the loop,
:func:`mtpgo.service.prefetch.prefetch_exports` exports the missing ones in parallel worker processes
(``Settings.export_workers``).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import tempfile
from pathlib import Path
from typing import Any

from mtpgo.models.build import load_checkpoint
from mtpgo.models.predictor import MTPGO
from mtpgo.service.backends import TorchRunner
from mtpgo.service.batcher import Batcher
from mtpgo.service.examples import EXAMPLE_HIGHWAY_SCENE, EXAMPLE_REQUEST
from mtpgo.service.metrics import ServiceMetrics
from mtpgo.service.onnx_backend import OnnxRunner, cached_export, exportable
from mtpgo.service.prefetch import prefetch_exports
from mtpgo.service.prepare import DATASET_ROAD, prepare_scene
from mtpgo.service.registry import LoadedModel, ModelRegistry, SceneRunner
from mtpgo.service.schemas import ModelInfo, SceneInput
from mtpgo.service.settings import Settings

__all__ = ["cache_dir", "file_sha256", "load_model", "load_store", "model_info"]

log = logging.getLogger(__name__)
WARMUP_SCENES: dict[str, SceneInput] = {
    "highway": SceneInput.model_validate(EXAMPLE_HIGHWAY_SCENE),
    "roundabout": SceneInput.model_validate(EXAMPLE_REQUEST["scenes"][0]),
}


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file."""
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def cache_dir(settings: Settings) -> Path:
    """Where ONNX graphs are cached: the configured dir, ``<store>/.onnx-cache``, or a temp dir."""
    if settings.cache_dir is not None:
        return settings.cache_dir
    preferred = settings.model_store / ".onnx-cache"
    try:
        preferred.mkdir(parents=True, exist_ok=True)
        if os.access(preferred, os.W_OK):
            return preferred
    except OSError:
        pass
    fallback = Path(tempfile.gettempdir()) / "mtpgo-onnx-cache"
    log.warning("model store %s is not writable; caching ONNX graphs in %s", settings.model_store, fallback)
    return fallback


def _floats(value: Any) -> dict[str, float]:
    if not isinstance(value, dict):
        return {}
    return {
        str(k): float(v) for k, v in value.items() if isinstance(v, int | float) and not isinstance(v, bool)
    }


def model_info(model: MTPGO, meta: dict[str, Any], checkpoint: str, sha256: str, backend: str) -> ModelInfo:
    """The :class:`ModelInfo` of a loaded model (``meta``: the checkpoint's metadata).

    Test metrics are read from ``meta["metrics"]`` (numbers only); ``meta["training"]`` is reported as
    the training facts, or, without that key, every other metadata entry.
    """
    cfg = model.config
    training = meta.get("training")
    if not isinstance(training, dict):
        training = {k: v for k, v in meta.items() if k != "metrics"}
    bounds = [float(b) for b in model.motion.bounds.tolist()]
    return ModelInfo(
        id=cfg.model_id,
        dataset=cfg.dataset,  # type: ignore[arg-type]
        road=DATASET_ROAD[cfg.dataset],  # type: ignore[arg-type]
        motion=cfg.motion,
        solver=cfg.solver,
        backend=backend,  # type: ignore[arg-type]
        default=False,
        components=cfg.components,
        history_steps=cfg.num_history,
        horizon_steps=cfg.horizon,
        input_bounds=dict(zip(model.motion.input_names, bounds, strict=True)),
        parameters=sum(p.numel() for p in model.parameters() if p.requires_grad),
        training=training,
        metrics=_floats(meta.get("metrics")),
        checkpoint=checkpoint,
        sha256=sha256,
        calibration=_calibration_block(model, meta),
        uncertainty=_uncertainty_block(meta),
    )


def _calibration_block(model: MTPGO, meta: dict[str, Any]) -> dict[str, Any] | None:
    """The checkpoint's fitted calibration, with the sidecar's test coverage before/after if recorded."""
    if not model.calibration.fitted:
        return None
    stored = meta.get("calibration")
    tested = stored.get("evaluated_on") if isinstance(stored, dict) else None
    return model.calibration.to_dict() | ({"evaluated_on": tested} if isinstance(tested, dict) else {})


def _uncertainty_block(meta: dict[str, Any]) -> dict[str, Any] | None:
    """The numbers (not the per-step curves) of the stored test uncertainty metrics."""
    stored = meta.get("uncertainty")
    if not isinstance(stored, dict):
        return None
    return {k: _floats(v) for k, v in stored.items() if isinstance(v, dict)}


def _runner(model: MTPGO, sha256: str, settings: Settings) -> SceneRunner:
    if settings.backend == "onnx" and exportable(model):
        try:
            return OnnxRunner(cached_export(model, sha256, cache_dir(settings)), threads=settings.threads)
        except Exception:
            log.exception("ONNX export/load of %s failed; serving it with torch", model.config.model_id)
    return TorchRunner(model)


def load_model(
    path: Path, settings: Settings, metrics: ServiceMetrics, sha256: str | None = None
) -> LoadedModel:
    """Load, back and warm up one checkpoint (any failure raises; :func:`load_store` records it).

    ``sha256``: the file's hash when the caller already has it (else it is computed).
    """
    model, meta = load_checkpoint(path)
    sha = sha256 or file_sha256(path)
    runner = _runner(model, sha, settings)
    backend = "onnx" if isinstance(runner, OnnxRunner) else "torch"
    rel = path.relative_to(settings.model_store).as_posix()
    info = model_info(model, meta, rel, sha, backend)
    if settings.warmup:
        scene = prepare_scene(WARMUP_SCENES[info.road], 0, info.dataset, info.history_steps)
        (out,) = runner([scene])
        if out.mean.shape[:1] != (scene.agents,):
            raise RuntimeError(f"warm-up returned means of shape {out.mean.shape} for {scene.agents} agents")
    batcher: Batcher[Any, Any] = Batcher(
        info.id,
        runner,
        max_agents=settings.max_batch_agents,
        max_delay_s=settings.max_batch_delay_ms / 1e3,
        queue_size=settings.queue_size,
        metrics=metrics,
        retry_after_s=settings.retry_after_s,
    )
    calibration = model.calibration if model.calibration.fitted else None
    return LoadedModel(info=info, steps=info.history_steps, batcher=batcher, calibration=calibration)


def load_store(registry: ModelRegistry, settings: Settings, metrics: ServiceMetrics) -> None:
    """Load every checkpoint of the store into ``registry`` (skips recorded), then finalize it."""
    store = settings.model_store
    paths = sorted(p for p in store.rglob("*.pt") if ".onnx-cache" not in p.parts) if store.is_dir() else []
    if not store.is_dir():
        log.warning("model store %s does not exist: serving no models", store)
    hashes: dict[Path, str] = {}
    for path in paths:
        with contextlib.suppress(OSError):  # load_model below fails on it too and records why
            hashes[path] = file_sha256(path)
    if settings.backend == "onnx" and hashes:
        try:
            prefetch_exports(list(hashes.items()), cache_dir(settings), settings.export_workers)
        except Exception:  # only a head start: the loop below exports (or skips) what is missing
            log.exception("parallel ONNX export failed; exporting while loading")
    for path in paths:
        rel = path.relative_to(store).as_posix()
        try:
            model = load_model(path, settings, metrics, hashes.get(path))
            if model.id in registry.models:
                raise ValueError(
                    f"model id {model.id} already loaded from {registry.models[model.id].info.checkpoint}"
                )
        except Exception as exc:
            log.debug("checkpoint %s failed", rel, exc_info=True)
            registry.skip(rel, f"{type(exc).__name__}: {exc}")
            continue
        registry.add(model)
        log.info("loaded %s from %s (%s backend)", model.id, rel, model.info.backend)
    for backend in ("onnx", "torch"):
        metrics.models_loaded.labels(backend).set(
            sum(m.info.backend == backend for m in registry.models.values())
        )
    registry.finalize()
