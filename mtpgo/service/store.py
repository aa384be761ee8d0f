"""Loading the model store: every checkpoint becomes a warmed-up :class:`LoadedModel`, or a skip.

The store is a directory searched recursively for ``*.pt`` checkpoints written by
:func:`mtpgo.models.build.save_checkpoint`. For each one, :func:`load_model`:

1. reads the file and its sidecar under the rules of :mod:`mtpgo.service.integrity` (regular files
   inside the store only, the sidecar's sha256 checked, the id matching the file's place);
2. rebuilds the model with :func:`mtpgo.models.build.load_checkpoint` from the bytes it hashed;
3. picks the backend: ONNX Runtime when the settings prefer it and the rollout exports
   (:func:`mtpgo.service.onnx_backend.exportable`), else torch; an ONNX graph must reproduce the torch
   model's prediction of the warm-up scene (a swapped or stale cached graph is re-exported, then
   refused); a failed export falls back to torch;
4. runs one prediction through the whole service path (warm-up), which must be finite, before the
   model counts as loaded.

A checkpoint that fails any step is recorded in the registry's ``skipped`` list with the reason (paths
relative to the store); the others still serve. ONNX graphs are cached in ``Settings.cache_dir``
(default ``<store>/.onnx-cache``, a new private temporary directory if the store is read-only), keyed by
the checkpoint's SHA-256; before the loop, :func:`mtpgo.service.prefetch.prefetch_exports` exports the
missing ones in parallel worker processes (``Settings.export_workers``).
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import tempfile
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import numpy as np

from mtpgo.metadata import strip_absolute_paths, strip_paths_in_text
from mtpgo.models.build import load_checkpoint
from mtpgo.models.predictor import MTPGO
from mtpgo.models.solvers import evaluation_budget
from mtpgo.service.batcher import Batcher
from mtpgo.service.integrity import StoreFile, check_place, read_sidecar, read_store_file
from mtpgo.service.metrics import ServiceMetrics
from mtpgo.service.onnx_backend import OnnxRunner, cached_export, cached_path, exportable
from mtpgo.service.prefetch import prefetch_exports
from mtpgo.service.prepare import DATASET_ROAD, PreparedScene, SceneOutput, prepare_scene
from mtpgo.service.registry import LoadedModel, ModelRegistry, SceneRunner
from mtpgo.service.schemas import ModelInfo, SceneInput
from mtpgo.service.settings import Settings
from mtpgo.service.torch_backend import TorchRunner
from mtpgo.service.wire_examples import EXAMPLE_HIGHWAY_SCENE, EXAMPLE_REQUEST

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


@functools.cache
def _private_cache(store: Path) -> Path:  # noqa: ARG001 (the cache key: one folder per store)
    """A new cache folder only this process's user can enter (one per store and process)."""
    return Path(tempfile.mkdtemp(prefix="mtpgo-onnx-"))


def cache_dir(settings: Settings) -> Path:
    """Where ONNX graphs are cached: the configured dir, ``<store>/.onnx-cache``, or a private temp dir."""
    if settings.cache_dir is not None:
        return settings.cache_dir
    preferred = settings.model_store / ".onnx-cache"
    try:
        preferred.mkdir(parents=True, exist_ok=True)
        if os.access(preferred, os.W_OK):
            return preferred
    except OSError:
        pass
    fallback = _private_cache(settings.model_store)
    log.warning("the model store is not writable; caching ONNX graphs in the private folder %s", fallback)
    return fallback


def _floats(value: Any) -> dict[str, float]:
    if not isinstance(value, dict):
        return {}
    return {
        str(k): float(v) for k, v in value.items() if isinstance(v, int | float) and not isinstance(v, bool)
    }


def _data_facts(training: dict[str, Any]) -> dict[str, Any]:
    data = training.get("data")
    return data if isinstance(data, dict) else {}


def model_info(model: MTPGO, meta: dict[str, Any], checkpoint: str, sha256: str, backend: str) -> ModelInfo:
    """The :class:`ModelInfo` of a loaded model.

    ``meta``: its verified sidecar, else the checkpoint's metadata.

    Test metrics are read from ``meta["metrics"]`` (numbers only); ``meta["training"]`` is reported as
    the training facts, or, without that key, every other metadata entry; absolute paths in them are
    cut to their last parts (:func:`mtpgo.metadata.strip_absolute_paths`).
    """
    cfg = model.config
    training = meta.get("training")
    if not isinstance(training, dict):
        training = {k: v for k, v in meta.items() if k != "metrics"}
    bounds = [float(b) for b in model.motion.bounds.tolist()]
    return ModelInfo(
        id=cfg.model_id,
        dataset=cfg.dataset,
        road=DATASET_ROAD[cfg.dataset],  # type: ignore[arg-type]
        motion=cfg.motion,
        solver=cfg.solver,
        backend=backend,  # type: ignore[arg-type]
        default=False,
        components=cfg.components,
        road_context=cfg.road_context,
        history_steps=cfg.num_history,
        horizon_steps=cfg.horizon,
        input_bounds=dict(zip(model.motion.input_names, bounds, strict=True)),
        parameters=sum(p.numel() for p in model.parameters() if p.requires_grad),
        training=strip_absolute_paths(training),
        metrics=_floats(meta.get("metrics")),
        tested_on="unseen sites" if _data_facts(training).get("test_set") == "unseen" else "own sites",
        checkpoint=checkpoint,
        sha256=sha256,
        calibration=_calibration_block(model, meta),
        uncertainty=_uncertainty_block(meta),
    )


PARITY_TOLERANCE = 1e-3  # m, m^2: ONNX vs torch on the warm-up scene (float32 rounding is ~1e-5)


def _agree(a: SceneOutput, b: SceneOutput) -> bool:
    return all(
        x.shape == y.shape and np.allclose(x, y, rtol=PARITY_TOLERANCE, atol=PARITY_TOLERANCE, equal_nan=True)
        for x, y in ((a.pi, b.pi), (a.mean, b.mean), (a.cov, b.cov))
    )


def _onnx_runner(model: MTPGO, sha256: str, settings: Settings, probe: PreparedScene) -> OnnxRunner | None:
    """The ONNX runner of ``model`` if its cached (or fresh) graph predicts what the model does."""
    reference = TorchRunner(model)([probe])[0]
    folder = cache_dir(settings)
    for attempt in ("cached", "re-exported"):
        runner = OnnxRunner(cached_export(model, sha256, folder), threads=settings.threads)
        if _agree(runner([probe])[0], reference):
            return runner
        log.error(
            "%s ONNX graph of %s does not reproduce the model: discarded", attempt, model.config.model_id
        )
        path = cached_path(sha256, folder)
        for stale in (path, path.with_suffix(".ort-opt.onnx")):
            stale.unlink(missing_ok=True)
    return None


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


def _runner(model: MTPGO, sha256: str, settings: Settings, probe: PreparedScene) -> SceneRunner:
    if settings.backend == "onnx" and exportable(model):
        try:
            onnx = _onnx_runner(model, sha256, settings, probe)
            if onnx is not None:
                return onnx
        except Exception:
            log.exception("ONNX export/load of %s failed; serving it with torch", model.config.model_id)
    return TorchRunner(model)


def _guard(settings: Settings) -> Callable[[float], AbstractContextManager[None]]:
    """The per-batch guard of a model's runner: solver evaluations and wall time."""

    def guard(deadline: float) -> AbstractContextManager[None]:
        cap = time.perf_counter() + settings.max_batch_seconds
        return evaluation_budget(settings.max_solver_evals, min(deadline, cap))

    return guard


def _scene_agents(scene: PreparedScene) -> int:
    return scene.agents


def load_model(path: Path, settings: Settings, metrics: ServiceMetrics) -> LoadedModel:
    """Load, back and warm up one checkpoint (any failure raises; :func:`load_store` records it)."""
    store = settings.model_store
    raw: StoreFile = read_store_file(path, store)
    sidecar = read_sidecar(path, store, raw.sha256)
    model, meta = load_checkpoint(raw.rel, data=raw.data)
    check_place(raw.rel, model.config.model_id, sidecar)
    road = DATASET_ROAD[model.config.dataset]
    probe = prepare_scene(
        WARMUP_SCENES[road], 0, model.config.dataset, model.config.num_history, model.config.road_context
    )
    runner = _runner(model, raw.sha256, settings, probe)
    backend = "onnx" if isinstance(runner, OnnxRunner) else "torch"
    info = model_info(model, sidecar if sidecar is not None else meta, raw.rel, raw.sha256, backend)
    if settings.warmup:
        (out,) = runner([probe])
        if out.mean.shape[:1] != (probe.agents,):
            raise RuntimeError(f"warm-up returned means of shape {out.mean.shape} for {probe.agents} agents")
        if not out.finite():
            raise RuntimeError("warm-up prediction is not finite (NaN or infinite weights?)")
    batcher: Batcher[Any, Any] = Batcher(
        info.id,
        runner,
        max_agents=settings.max_batch_agents,
        max_delay_s=settings.max_batch_delay_ms / 1e3,
        queue_size=settings.queue_size,
        metrics=metrics,
        retry_after_s=settings.retry_after_s,
        scene_agents=_scene_agents,
        guard=_guard(settings),
        release_agents=settings.release_memory_agents,
    )
    calibration = model.calibration if model.calibration.fitted else None
    return LoadedModel(
        info=info,
        steps=info.history_steps,
        batcher=batcher,
        metrics_verified=sidecar is not None,
        calibration=calibration,
        context=model.config.road_context,
    )


def _canonical_first(store: Path, path: Path) -> tuple[bool, str]:
    """Load order: checkpoints at their place in a data-set folder first.

    So a stray file claiming the same id is the duplicate refused.
    """
    parts = path.relative_to(store).parts
    return (not (len(parts) == 2 and parts[0] in DATASET_ROAD), path.as_posix())


def _reason(exc: Exception, path: Path, store: Path) -> str:
    """A skip reason that names files relative to the store only."""
    text = f"{type(exc).__name__}: {exc}"
    for prefix in {str(path.parent.resolve()), str(path.parent)}:
        text = text.replace(prefix + os.sep, "")
    for prefix in {str(store.resolve()), str(store)}:
        text = text.replace(prefix + os.sep, "")
    return strip_paths_in_text(text)


def load_store(registry: ModelRegistry, settings: Settings, metrics: ServiceMetrics) -> None:
    """Load every checkpoint of the store into ``registry`` (skips recorded), then finalize it."""
    store = settings.model_store
    found = (p for p in store.rglob("*.pt") if ".onnx-cache" not in p.parts) if store.is_dir() else ()
    paths = sorted(found, key=lambda p: _canonical_first(store, p))
    if not store.is_dir():
        log.warning("the model store does not exist: serving no models")
    hashes: dict[Path, str] = {}
    for path in paths:
        try:
            hashes[path] = read_store_file(path, store).sha256
        except (OSError, ValueError):  # load_model below fails on it too and records why
            continue
    if settings.backend == "onnx" and hashes:
        try:
            prefetch_exports(list(hashes.items()), cache_dir(settings), settings.export_workers)
        except Exception:  # only a head start: the loop below exports (or skips) what is missing
            log.exception("parallel ONNX export failed; exporting while loading")
    for path in paths:
        rel = path.relative_to(store).as_posix()
        try:
            model = load_model(path, settings, metrics)
            if model.id in registry.models:
                raise ValueError(
                    f"model id {model.id} already loaded from {registry.models[model.id].info.checkpoint}: "
                    "a second checkpoint with the same id is refused"
                )
        except Exception as exc:
            log.debug("checkpoint %s failed", rel, exc_info=True)
            registry.skip(rel, _reason(exc, path, store))
            continue
        registry.add(model)
        log.info("loaded %s from %s (%s backend)", model.id, rel, model.info.backend)
    for backend in ("onnx", "torch"):
        metrics.models_loaded.labels(backend).set(
            sum(m.info.backend == backend for m in registry.models.values())
        )
    registry.finalize()
