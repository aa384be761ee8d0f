"""The one construction path of MTP-GO models, and their checkpoints.

Training, evaluation, export and the service all build models with :func:`build_model` and read
checkpoints with :func:`load_checkpoint`. A checkpoint is a ``torch.save`` file holding only plain types
and tensors, so it loads with ``torch.load(..., weights_only=True)``::

    {
        "format": "mtpgo-checkpoint",
        "version": 1,
        "config": ModelConfig.to_dict(),   # input_bounds set to the bounds actually used
        "input_bounds": [b1, b2],
        "state_dict": {name: tensor},
        "meta": {...},                     # caller's plain-typed data (training set, metrics, ...)
        "calibration": Calibration.to_dict(),  # optional: absent (older files) loads as the identity
    }
"""

from __future__ import annotations

import dataclasses
import io
import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Final

import torch

from mtpgo.models.calibration import Calibration
from mtpgo.models.config import ModelConfig
from mtpgo.models.predictor import MTPGO

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "CheckpointError",
    "build_model",
    "load_checkpoint",
    "save_checkpoint",
]

logger = logging.getLogger(__name__)

CHECKPOINT_FORMAT: Final[str] = "mtpgo-checkpoint"
CHECKPOINT_VERSION: Final[int] = 1
_KEYS: Final[tuple[str, ...]] = ("format", "version", "config", "input_bounds", "state_dict", "meta")
_PLAIN = (str, int, float, bool, type(None))


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable or not an mtpgo checkpoint of a supported version."""

    def __init__(self, path: str | os.PathLike[str], problem: str) -> None:
        super().__init__(f"checkpoint {os.fspath(path)!r}: {problem}")
        self.path = os.fspath(path)
        self.problem = problem


def build_model(config: ModelConfig | Mapping[str, Any]) -> MTPGO:
    """Build an MTP-GO model (randomly initialised) from a config or its dict form.

    Args:
        config: a :class:`ModelConfig`, or a mapping accepted by :meth:`ModelConfig.from_dict`.

    Raises:
        ValueError: unknown dataset, motion model, solver or config key (the message lists the valid
            ones), or an invalid value.
    """
    if not isinstance(config, ModelConfig):
        config = ModelConfig.from_dict(config)
    return MTPGO(config)


def _check_plain(value: Any, where: str) -> None:
    if isinstance(value, _PLAIN):
        return
    if isinstance(value, list | tuple):
        for i, item in enumerate(value):
            _check_plain(item, f"{where}[{i}]")
        return
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                raise ValueError(f"{where}: keys must be str, got {key!r}")
            _check_plain(item, f"{where}[{key!r}]")
        return
    raise ValueError(f"{where} must hold only str/int/float/bool/None/list/dict, got {type(value).__name__}")


def save_checkpoint(
    path: str | os.PathLike[str], model: MTPGO, extra_meta: Mapping[str, Any] | None = None
) -> None:
    """Write ``model`` with its config (and ``extra_meta``) to ``path`` (parent folders created).

    Args:
        path: destination file.
        model: the model.
        extra_meta: plain-typed data stored under ``"meta"`` (str keys; str, int, float, bool, None,
            lists and dicts).

    Raises:
        ValueError: ``extra_meta`` holds another type.
    """
    meta = dict(extra_meta or {})
    _check_plain(meta, "extra_meta")
    bounds = [float(v) for v in model.motion.bounds.tolist()]
    config = dataclasses.replace(model.config, input_bounds=(bounds[0], bounds[1]))
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "config": config.to_dict(),
        "input_bounds": bounds,
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "meta": meta,
        "calibration": model.calibration.to_dict(),
    }
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(target.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(target)  # atomic: a reader never sees half a file
    logger.info("saved checkpoint %s (%s)", target, config.model_id)


def with_legacy_defaults(config: Mapping[str, Any]) -> dict[str, Any]:
    """A stored config with the fields added since it was written set to what they meant then.

    ``gnn`` (added later) was PyG's layer (a record only: it runs as ``"dense"`` does, the same
    weights), ``scale_inputs`` and ``input_offset`` were off and the neural ODEs' fields output raw
    units (``node_output_scale`` 1); a config written now names all four.
    """
    legacy = {
        "gnn": "pyg",
        "scale_inputs": False,
        "node_output_scale": 1.0,
        "input_offset": False,
    }
    return {**legacy, **config}


def load_checkpoint(
    path: str | os.PathLike[str], map_location: str | torch.device = "cpu", *, data: bytes | None = None
) -> tuple[MTPGO, dict[str, Any]]:
    """Rebuild a model from a checkpoint file alone.

    Args:
        path: a file written by :func:`save_checkpoint`.
        map_location: device for the tensors.
        data: the file's bytes, already read (and verified) by the caller; ``path`` then only names
            it in errors.

    Returns:
        The model (in eval mode, with its stored calibration or the identity) and the stored ``meta``.

    Raises:
        CheckpointError: the file is missing, corrupt, not an mtpgo checkpoint, of another version, or
            its config or weights do not fit the model it describes.
    """
    if data is None and not Path(path).is_file():
        raise CheckpointError(path, "no such file")
    try:
        source = path if data is None else io.BytesIO(data)
        payload = torch.load(source, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many types for a damaged or foreign file
        raise CheckpointError(
            path, f"cannot be read as a torch checkpoint ({type(exc).__name__}: {exc})"
        ) from exc
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(path, f"not an mtpgo checkpoint (expected format {CHECKPOINT_FORMAT!r})")
    missing = [k for k in _KEYS if k not in payload]
    if missing:
        raise CheckpointError(path, f"missing entries {missing}")
    if payload["version"] != CHECKPOINT_VERSION:
        raise CheckpointError(
            path, f"format version {payload['version']!r}, this mtpgo reads {CHECKPOINT_VERSION}"
        )
    try:
        model = build_model(with_legacy_defaults(payload["config"]))
    except (TypeError, ValueError) as exc:
        raise CheckpointError(path, f"invalid config: {exc}") from exc
    state = payload["state_dict"]
    if not isinstance(state, dict):
        raise CheckpointError(path, "state_dict is not a dict")
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise CheckpointError(path, f"weights do not fit {model.config.model_id}: {exc}") from exc
    calibration = payload.get("calibration")
    if calibration is not None:
        try:
            model.calibration = Calibration.from_dict(calibration, model.config.horizon)
        except (TypeError, ValueError, AttributeError) as exc:
            raise CheckpointError(path, f"invalid calibration: {exc}") from exc
    model.eval()
    meta = payload["meta"]
    return model, dict(meta) if isinstance(meta, dict) else {}
