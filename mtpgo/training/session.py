"""The typed state of a training run: :class:`Progress` (resumable), :class:`Session`, :class:`EpochResult`.

``last.pt`` holds the model config, weights, optimizer state, :meth:`Progress.to_dict` and every
rank's RNG state (:meth:`Session.save_state`); :mod:`mtpgo.training.trainer` works on these.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DistributedSampler, Subset

from mtpgo.data.dataset import SceneDataset
from mtpgo.models.losses import LossWeights
from mtpgo.models.predictor import MTPGO
from mtpgo.training.config import TrainConfig
from mtpgo.training.distributed import World

__all__ = ["EpochResult", "Progress", "Session"]


@dataclass
class Progress:
    """Where a run stands; ``last.pt`` stores it as a plain dict (:meth:`to_dict`) to resume from.

    Attributes:
        planned_epochs: epochs the run plans now (refitted to the budget after every epoch).
        epoch: finished epochs.
        step_in_epoch: optimizer steps taken in the current epoch.
        steps: optimizer steps in all.
        seconds: training wall time before this session [s].
        best_val_ade: the best validation ADE so far (the selection criterion of ``best.pt``).
        best_epoch: the (fractional) epoch of ``best.pt``; -1 before the first validation.
        history: the ``metrics.csv`` rows.
        skipped_steps: steps whose loss or gradient was not finite (no update).
    """

    planned_epochs: int
    epoch: int = 0
    step_in_epoch: int = 0
    steps: int = 0
    seconds: float = 0.0
    best_val_ade: float = math.inf
    best_epoch: float = -1
    history: list[dict[str, float]] = field(default_factory=list)
    skipped_steps: int = 0

    def to_dict(self) -> dict[str, Any]:
        """The plain dict ``last.pt`` holds."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Progress:
        """Inverse of :meth:`to_dict`."""
        return cls(**data)


@dataclass
class Session:
    """One training session: the run's configuration, data, model, optimizer, progress and clock.

    Attributes:
        cfg: the configuration in effect (its kinematics weight 0 for models without a velocity).
        requested: the configuration as given (``train.json``'s ``train_config``).
        world: the process group (one process without ``torchrun``).
        train_ds, val_ds: the training split and the validation scenes used.
        sizes: split sizes for ``train.json``.
        model: the model; ``net`` wraps it in DDP under ``torchrun``.
        opt: the optimizer.
        sampler: the seeded per-epoch shuffle.
        progress: the resumable state.
        writer: the TensorBoard writer, if any.
        started: ``time.perf_counter()`` at the session start.
        last_save: ``time.perf_counter()`` of the last ``last.pt``.
        stop_reason: ``""`` while running, else ``max_steps``, ``budget``, ``non_finite`` or ``interrupted``.
        skipped_in_a_row: optimizer steps skipped in a row (non-finite loss or gradient).
    """

    cfg: TrainConfig
    requested: TrainConfig
    world: World
    train_ds: SceneDataset
    val_ds: Subset[Any]
    sizes: dict[str, int]
    model: MTPGO
    net: torch.nn.Module
    opt: torch.optim.Optimizer
    sampler: DistributedSampler[Any]
    progress: Progress
    writer: Any
    started: float
    last_save: float
    stop_reason: str = ""
    skipped_in_a_row: int = 0

    @property
    def out(self) -> Path:
        """The run folder."""
        return self.cfg.out_dir

    def elapsed(self) -> float:
        """Training wall time over all sessions [s]."""
        return self.progress.seconds + time.perf_counter() - self.started

    def save_state(self) -> None:
        """Write ``last.pt`` (weights, optimizer, progress, every rank's RNG state)."""
        rng_states = self.world.gather(torch.get_rng_state())
        if self.world.main:
            progress = self.progress.to_dict() | {"seconds": self.elapsed()}
            _save_last(self.out / "last.pt", self.model, self.opt, progress, rng_states)
        self.last_save = time.perf_counter()


@dataclass
class EpochResult:
    """What :func:`train_epoch` measured over the steps of one (possibly partial) epoch."""

    epoch: int
    planned: int
    lr: float
    weights: LossWeights
    sums: dict[str, float]
    batches: int
    scenes: int  # the epoch's scenes (this rank's share)

    def done(self, progress: Progress, batch_size: int) -> bool:
        """Whether every scene of the epoch was stepped over."""
        return progress.step_in_epoch * batch_size >= self.scenes


def _save_last(
    path: Path, model: MTPGO, opt: torch.optim.Optimizer, progress: dict[str, Any], rng: list[Any]
) -> None:
    payload = {
        "model_config": model.config.to_dict(),
        "model": model.state_dict(),
        "optimizer": opt.state_dict(),
        "progress": progress,
        "rng": rng,
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)
