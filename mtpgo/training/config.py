"""The training configuration (everything ``mtpgo train`` takes), JSON-serialisable.

A :class:`TrainConfig` holds the :class:`~mtpgo.models.config.ModelConfig` of the model it trains
(``model``) beside the procedure's own fields; ``mtpgo train``'s flags are generated from both
(:mod:`mtpgo.training.args`), and ``mtpgo reproduce`` hands its trainings a serialized one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Final

from mtpgo.models.build import with_legacy_defaults
from mtpgo.models.config import ModelConfig
from mtpgo.models.losses import LossSchedule
from mtpgo.models.motion import LEARNED_MOTION_MODELS
from mtpgo.training.bounds import DEFAULT_PERCENTILE

PLAN_WINDOW: Final = 3  # epochs whose mean time TrainConfig.fit_plan projects the rest of the budget with

__all__ = ["TrainConfig"]


@dataclass(frozen=True)
class TrainConfig:
    """One training run (defaults: the paper's procedure, see docs/training.md).

    Args:
        model: the model to train, with a learned motion model (``LEARNED_MOTION_MODELS``); its
            ``input_bounds``, when ``None``, are estimated from the training split
            (:func:`mtpgo.training.bounds.input_bounds` at ``bound_percentile``).
        data: scene-cache root written by ``mtpgo data prepare`` (holds ``<dataset>/train.pt`` ...).
        out: run folder: ``best.pt``, ``last.pt``, ``metrics.csv``, ``train.json``.
        epochs: epochs at most (the loss schedule is laid out over the planned epochs).
        batch_size: scenes per optimizer step (paper: 128; per process under ``torchrun``).
        lr: Adam learning rate (paper: 1e-4).
        lr_final: learning-rate factor reached at the last planned epoch (cosine annealing).
        grad_clip: gradient-norm clip.
        seed: seeds the initial weights, the shuffling and the teacher-forcing draws.
        max_minutes: wall-clock budget; after every epoch the planned epochs are refitted to what the
            budget affords at the recent epoch time (:meth:`fit_plan`), and training stops
            (resumably, after validating its last weights) when the budget is spent.
        max_steps: stop (resumably) after this many optimizer steps in all (for tests and interruption).
        workers: data-loader worker processes.
        teacher_forcing: initial teacher-forcing probability (decays linearly to 0 over the first
            quarter of the planned epochs).
        kinematics_weight: weight of the speed/yaw supervision (models whose state has a velocity).
        mode_weight: weight of the mixture weights' cross-entropy against each agent's best
            component (:func:`mtpgo.models.losses.mode_loss`; 0, the paper, leaves it out).
        bound_percentile: percentile of the implied inputs that sets the input bounds.
        val_scenes: validate on the first ``val_scenes`` validation scenes (``None``: all).
        epoch_scenes: scenes per epoch (a fresh seeded random subset each epoch; ``None``: the whole
            training split). Short budgets use it to validate, log and anneal more often.
        checkpoint_minutes: also write ``last.pt`` inside an epoch this often.
        threads: torch intra-op threads (``None``: leave torch's default).
        tensorboard: also log to TensorBoard under ``out/tb`` (needs the ``tensorboard`` package).
        init: a checkpoint whose weights start the training (fine-tuning; ``None``: fresh weights). It
            must be of the same data set and motion model; its network sizes and what the weights mean
            (:data:`mtpgo.training.trainer.INHERITED_FIELDS`) replace ``model``'s, its input bounds too
            unless ``model.input_bounds`` is given, and its calibration is refitted after training. The
            loss schedule then skips the EWTA and teacher-forcing phases (:meth:`schedule`).
    """

    model: ModelConfig
    data: str = "data_cache/standard/cache"
    out: str = "runs/train"
    epochs: int = 100
    batch_size: int = 128
    lr: float = 1e-4
    lr_final: float = 0.1
    grad_clip: float = 5.0
    seed: int = 0
    max_minutes: float | None = None
    max_steps: int | None = None
    workers: int = 0
    teacher_forcing: float = 0.5
    kinematics_weight: float = 0.5
    mode_weight: float = 0.0
    bound_percentile: float = DEFAULT_PERCENTILE
    val_scenes: int | None = 1024
    epoch_scenes: int | None = None
    checkpoint_minutes: float = 5.0
    threads: int | None = None
    tensorboard: bool = False
    init: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.model, ModelConfig):
            raise TypeError(f"model must be a ModelConfig, got {type(self.model).__name__}")
        if self.model.motion not in LEARNED_MOTION_MODELS:
            raise ValueError(
                f"unknown learned motion model {self.model.motion!r}; "
                f"valid: {', '.join(LEARNED_MOTION_MODELS)}"
            )
        for name in ("epochs", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        for name in ("lr", "grad_clip", "checkpoint_minutes"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        if not self.mode_weight >= 0:
            raise ValueError(f"mode_weight must not be negative, got {self.mode_weight!r}")
        if self.max_minutes is not None and not (math.isfinite(self.max_minutes) and self.max_minutes > 0):
            raise ValueError(f"max_minutes must be positive, got {self.max_minutes!r}")
        if not 0.0 < self.lr_final <= 1.0:
            raise ValueError(f"lr_final must lie in (0, 1], got {self.lr_final!r}")

    @property
    def out_dir(self) -> Path:
        """The run folder."""
        return Path(self.out)

    def schedule(self, epochs: int) -> LossSchedule:
        """The loss schedule over ``epochs`` planned epochs.

        EWTA for the first eighth (at least one epoch when there are three or more), EWTA blended into
        the NLL until a quarter, NLL (+ speed/yaw) afterwards; teacher forcing decays over the first
        quarter. Fine-tuning (:attr:`init`) trains on the NLL (+ speed/yaw) from the first epoch, without
        teacher forcing: restarting EWTA would undo the trained mixture's weights and spreads.
        """
        if self.init is not None:
            return LossSchedule(
                epochs=epochs,
                components=self.model.components,
                ewta_epochs=0,
                blend_epochs=0,
                teacher_forcing_epochs=0,
                kinematics_weight=self.kinematics_weight,
                mode_weight=self.mode_weight,
            )
        ewta = max(1, epochs // 8) if epochs >= 3 else 0
        blend = max(ewta + 1, epochs // 4) if epochs >= 3 else 0
        return LossSchedule(
            epochs=epochs,
            components=self.model.components,
            ewta_epochs=ewta,
            blend_epochs=blend,
            teacher_forcing=self.teacher_forcing,
            teacher_forcing_epochs=max(1, epochs // 4),
            kinematics_weight=self.kinematics_weight,
            mode_weight=self.mode_weight,
        )

    def fit_plan(self, planned: int, epoch_ends_s: Sequence[float]) -> int:
        """The planned epochs once epochs ended at the cumulative wall times ``epoch_ends_s`` [s].

        Without ``max_minutes`` the plan stands. With it, after every epoch, the plan becomes the
        epochs done plus those the rest of the budget affords at the mean time of the last
        ``PLAN_WINDOW`` epochs, at most ``epochs``, never fewer than the epochs done. It may grow
        again, as far as the loss schedule's phases (EWTA, blend, teacher forcing) that have ended
        stay ended. The recent window, and refitting after every epoch, keep one slow epoch from
        cutting the plan for good and let a run that slows down still end its schedule (the runs that
        showed both: docs/training.md).
        """
        done = len(epoch_ends_s)
        if self.max_minutes is None or done < 1:
            return planned
        k = min(PLAN_WINDOW, done)
        start = epoch_ends_s[-1 - k] if done > k else 0.0
        per_epoch = max((epoch_ends_s[-1] - start) / k, 1e-6)
        left = self.max_minutes * 60.0 - epoch_ends_s[-1]
        fit = max(done, min(self.epochs, done + math.floor(left / per_epoch)))
        # growing moves the schedule's phase ends later: keep those the run has passed behind it
        # (a grown plan must not send a run in its NLL phase back to EWTA or teacher forcing)
        ends = ("ewta_end", "blend_end", "teacher_forcing_epochs")
        passed = [e for e in ends if getattr(self.schedule(planned), e) <= done]
        while fit > planned and any(getattr(self.schedule(fit), e) > done for e in passed):
            fit -= 1
        return fit

    def lr_at(self, epoch: int, epochs: int) -> float:
        """Cosine annealing from ``lr`` (epoch 0) to ``lr * lr_final`` (last planned epoch)."""
        frac = epoch / (epochs - 1) if epochs > 1 else 1.0
        return self.lr * (
            self.lr_final + (1.0 - self.lr_final) * 0.5 * (1.0 + math.cos(math.pi * min(frac, 1.0)))
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dict, the model's under ``"model"`` (:meth:`ModelConfig.to_dict`)."""
        rest = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "model"}
        return {"model": self.model.to_dict(), **rest}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        """Inverse of :meth:`to_dict`; also reads the flat dicts written before ``model`` existed.

        Those hold the model fields beside the others; the ones added since are read as they meant then
        (:func:`~mtpgo.models.build.with_legacy_defaults`).

        Raises:
            ValueError: unknown keys (listing the valid ones) or invalid values.
        """
        kwargs = dict(data)
        model = kwargs.pop("model", None)
        if model is None:  # flat: TrainConfig copied some ModelConfig fields
            copied = {f.name for f in fields(ModelConfig)} & set(kwargs)
            model = with_legacy_defaults({k: kwargs.pop(k) for k in sorted(copied)})
        valid = [f.name for f in fields(cls)]
        unknown = sorted(set(kwargs) - set(valid))
        if unknown:
            raise ValueError(f"unknown TrainConfig keys {unknown}; valid: {', '.join(valid)}")
        config = model if isinstance(model, ModelConfig) else ModelConfig.from_dict(model)
        return cls(model=config, **kwargs)
