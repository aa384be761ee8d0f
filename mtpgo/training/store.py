"""The shipped model store: one directory the service reads.

Layout (``models/store/`` in the repository)::

    models/store/<dataset>/<motion>-<solver>.pt     checkpoint (mtpgo.models.build.save_checkpoint)
    models/store/<dataset>/<motion>-<solver>.json   metadata sidecar

The checkpoint's ``meta`` and the sidecar hold the same metadata (:func:`write_entry`)::

    {
      "id": "round/2xi-rk4", "dataset": "round", "motion": "2xi", "solver": "rk4",
      "checkpoint": "round/2xi-rk4.pt", "parameters": 149364,
      "input_bounds": {"ax": 4.1, "ay": 3.9},
      "training": {data: generator, seeds, minutes, samples; epochs, steps, seconds, budget, lr, ...},
      "metrics": {"ade": ..., "fde": ..., "mr": ..., "apde": ..., "anll": ..., "fnll": ..., "agents": ...},
      "metrics_target": {... the same over target vehicles only ...},
      "evaluation": {"split": "test", "batch_size": 128, "scenes": ...},
      "inference": {"mean_ms": ..., "ci95_ms": [lo, hi], ...},
      "history": [{epoch, wall_s, val_ade, val_anll, ...}, ...],
      "test_sets": {"unseen": {"metrics", "metrics_target", "scenes"}, "ood": ...}  (optional)
    }

``metrics`` are the test metrics over all agents (the paper's averaging); ``mtpgo evaluate`` on the
checkpoint recomputes them. No absolute path of the training machine is written
(:func:`mtpgo.metadata.strip_absolute_paths`); :func:`scrub_sidecars` rewrites sidecars written before
that rule (``python -m mtpgo.training.scrub``), leaving the checkpoints and their hashes as they are.
``test_sets`` (``mtpgo reproduce --corpus``) are the leave-site-out test sets of
:mod:`mtpgo.training.generalisation`.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mtpgo.metadata import strip_absolute_paths
from mtpgo.models.build import load_checkpoint, save_checkpoint, with_legacy_defaults
from mtpgo.models.config import ModelConfig
from mtpgo.models.motion import BASELINE_MOTION_MODELS
from mtpgo.models.predictor import MTPGO
from mtpgo.paths import DEFAULT_STORE
from mtpgo.scene import default_context

__all__ = [
    "DEFAULT_STORE",
    "entry_context",
    "entry_paths",
    "read_entries",
    "read_entry",
    "scrub_sidecars",
    "store_size",
    "trained_on_corpus",
    "update_sidecar",
    "write_entry",
]


def entry_paths(store: Path, model_id: str) -> tuple[Path, Path]:
    """Checkpoint and sidecar paths of ``<dataset>/<motion>-<solver>`` inside ``store``.

    Raises:
        ValueError: the id is not of that form.
    """
    dataset, sep, name = model_id.partition("/")
    if not sep or "/" in name or "-" not in name or not dataset or ".." in model_id:
        raise ValueError(f"model id must be <dataset>/<motion>-<solver>, got {model_id!r}")
    base = Path(store) / dataset / name
    return base.with_suffix(".pt"), base.with_suffix(".json")


def _plain(value: Any) -> Any:
    """JSON-safe copy: non-finite floats become ``None``."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def write_entry(store: Path, model: MTPGO, meta: Mapping[str, Any]) -> tuple[Path, Path]:
    """Write ``model`` and its metadata into the store (checkpoint first, then the sidecar).

    The id, dataset, motion, solver, checkpoint path, parameter count, input bounds and the whole
    ``model_config`` are filled in from the model; ``meta`` supplies the rest (training, metrics,
    inference, history).

    Returns:
        The checkpoint and sidecar paths.
    """
    cfg = model.config
    pt, side = entry_paths(store, cfg.model_id)
    bounds = [float(v) for v in model.motion.bounds.tolist()]
    full = {
        "id": cfg.model_id,
        "dataset": cfg.dataset,
        "motion": cfg.motion,
        "solver": cfg.solver,
        "checkpoint": pt.relative_to(store).as_posix(),
        "parameters": sum(p.numel() for p in model.parameters() if p.requires_grad),
        "input_bounds": dict(zip(model.motion.input_names, bounds, strict=True)),
        "model_config": _plain(cfg.to_dict()),
        **strip_absolute_paths(_plain(dict(meta))),
    }
    save_checkpoint(pt, model, full)
    full["sha256"] = hashlib.sha256(pt.read_bytes()).hexdigest()
    _write_sidecar(side, full)
    return pt, side


def _write_sidecar(side: Path, content: Mapping[str, Any]) -> None:
    tmp = side.with_name(side.name + ".tmp")
    tmp.write_text(json.dumps(content, indent=1, sort_keys=False) + "\n")
    tmp.replace(side)


def entry_context(entry: Mapping[str, Any]) -> str | None:
    """The road context an entry's model reads (``None``: a baseline, it reads none)."""
    config = entry.get("model_config")
    if config is None:  # sidecars written before they held the config: the paper's context
        return None if entry.get("motion") in BASELINE_MOTION_MODELS else default_context(entry["dataset"])
    return ModelConfig.from_dict(with_legacy_defaults(dict(config))).reads_context


def trained_on_corpus(entry: Mapping[str, Any]) -> bool:
    """Whether a sidecar's model was trained on the corpus (``training.data.source``)."""
    data = (entry.get("training") or {}).get("data")
    return isinstance(data, Mapping) and data.get("source") == "corpus"


def update_sidecar(store: Path, model_id: str, extra: Mapping[str, Any]) -> None:
    """Add or replace top-level keys of an entry's sidecar (the checkpoint and its sha256 stay)."""
    _, side = entry_paths(store, model_id)
    content = json.loads(side.read_text())
    _write_sidecar(side, content | strip_absolute_paths(_plain(dict(extra))))


def scrub_sidecars(store: Path) -> list[Path]:
    """Strip absolute paths from every sidecar of ``store`` (checkpoints untouched); the rewritten ones."""
    changed = []
    for side in sorted(Path(store).glob("*/*.json")):
        content = json.loads(side.read_text())
        clean = strip_absolute_paths(content)
        if clean != content:
            _write_sidecar(side, clean)
            changed.append(side)
    return changed


def scrub_checkpoints(store: Path) -> list[Path]:
    """Strip absolute paths from the ``meta`` of every checkpoint of ``store``; the rewritten ones.

    Weights, config and calibration are unchanged; the new ``sha256`` goes into the sidecar.
    """
    changed = []
    for pt in sorted(Path(store).glob("*/*.pt")):
        model, meta = load_checkpoint(pt)
        clean = strip_absolute_paths(meta)
        if clean == meta:
            continue
        save_checkpoint(pt, model, clean)
        side = pt.with_suffix(".json")
        if side.is_file():
            _write_sidecar(
                side, {**json.loads(side.read_text()), "sha256": hashlib.sha256(pt.read_bytes()).hexdigest()}
            )
        changed.append(pt)
    return changed


def read_entry(store: Path, model_id: str) -> dict[str, Any] | None:
    """The sidecar of ``model_id``, or ``None`` when the entry (checkpoint or sidecar) is missing."""
    pt, side = entry_paths(store, model_id)
    if not (pt.is_file() and side.is_file()):
        return None
    data: dict[str, Any] = json.loads(side.read_text())
    return data


def read_entries(store: Path) -> dict[str, dict[str, Any]]:
    """Every complete entry of the store, by model id."""
    out: dict[str, dict[str, Any]] = {}
    for side in sorted(Path(store).glob("*/*.json")):
        if side.with_suffix(".pt").is_file():
            data = json.loads(side.read_text())
            out[str(data.get("id", f"{side.parent.name}/{side.stem}"))] = data
    return out


def store_size(store: Path) -> int:
    """Total bytes of the store's files (not the service's hidden caches, such as ``.onnx-cache``)."""
    root = Path(store)
    files = (p for p in root.rglob("*") if p.is_file())
    return sum(
        p.stat().st_size for p in files if not any(part.startswith(".") for part in p.relative_to(root).parts)
    )
