"""The training loop of ``mtpgo train``: the paper's procedure, resumable, budgeted, DDP-ready.

Per epoch ``e`` of ``E`` planned: learning rate :meth:`TrainConfig.lr_at`, loss weights from
:meth:`TrainConfig.schedule` (EWTA warm-up, then mixture NLL + speed/yaw supervision, teacher forcing
decaying early), Adam steps with gradient-norm clipping, then validation (ADE/FDE/MR/ANLL/FNLL over
``val_scenes`` validation scenes spread evenly over the split, so over all its recordings or sites),
a row of ``metrics.csv``, ``best.pt`` when the validation ADE improves (the selection criterion) and
``last.pt`` (weights, optimizer, RNG states, progress), from which ``resume=True`` continues
bit-for-bit. Shuffling is a seeded permutation per epoch (``DistributedSampler(seed=seed)`` +
``set_epoch``), so a resumed run sees the same batches.

:func:`train` is four steps around one typed state, :class:`Session` (its resumable part is
:class:`Progress`): :func:`start_session` (data, bounds, model, optimizer, or ``last.pt``),
:func:`train_epoch` (the optimizer steps of one epoch, until it ends or a stop), :func:`end_epoch`
(validation, ``metrics.csv``, ``best.pt``, the plan refitted to the budget) and :func:`finish` (``train.json``
and the :class:`TrainResult`).
"""

from __future__ import annotations

import csv
import dataclasses
import gc
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DistributedSampler, Subset
from tqdm import tqdm

from mtpgo.data.cache import load_manifest, load_split
from mtpgo.data.dataset import make_loader, spread
from mtpgo.models.build import build_model, load_checkpoint, save_checkpoint, with_legacy_defaults
from mtpgo.models.config import ModelConfig
from mtpgo.models.losses import training_loss
from mtpgo.models.predictor import MTPGO
from mtpgo.scene import default_context
from mtpgo.training.bounds import input_bounds
from mtpgo.training.config import TrainConfig
from mtpgo.training.distributed import setup_world
from mtpgo.training.evaluate import evaluate_model
from mtpgo.training.session import EpochResult, Progress, Session

__all__ = [
    "CSV_COLUMNS",
    "MAX_SKIPPED_IN_A_ROW",
    "TrainResult",
    "end_epoch",
    "finish",
    "start_session",
    "train",
    "train_epoch",
]

log = logging.getLogger(__name__)

MAX_SKIPPED_IN_A_ROW = 50  # skipped steps in a row after which a run stops (``non_finite``)

CSV_COLUMNS = (
    "epoch", "steps", "wall_s", "lr", "ewta_k", "teacher_forcing", "train_loss", "train_ewta", "train_nll",
    "train_kinematics", "train_mode", "val_ade", "val_fde", "val_mr", "val_apde", "val_anll", "val_fnll",
)  # fmt: skip


@dataclass
class TrainResult:
    """What a (possibly partial) run produced.

    Attributes:
        best: path of the best checkpoint (``None`` before the first validation).
        last: path of the resumable state.
        history: one dict per finished epoch (the ``metrics.csv`` rows).
        seconds: training wall time (training + validation, summed over sessions).
        finished: all planned epochs done (False when stopped by ``max_steps``, the budget or Ctrl-C).
        summary: the ``train.json`` content.
    """

    best: Path | None
    last: Path
    history: list[dict[str, float]]
    seconds: float
    finished: bool
    summary: dict[str, Any] = field(default_factory=dict)


def _write_csv(path: Path, history: list[dict[str, float]]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(history)


def _data_facts(cfg: TrainConfig, sizes: dict[str, int]) -> dict[str, Any]:
    manifest = load_manifest(Path(cfg.data), cfg.model.dataset) or {}
    facts: dict[str, Any] = {"cache": str(cfg.data), "samples": sizes, "key": manifest.get("key")}
    facts["recordings"] = manifest.get("recordings")
    standard = Path(cfg.data).parent / "standard.json"
    if standard.is_file():  # written by mtpgo.training.standard next to the cache
        facts["generator"] = json.loads(standard.read_text()).get(cfg.model.dataset)
    return facts


def cache_context(cache: Path, dataset: str, wanted: str | None) -> str | None:
    """The road context of the scenes in ``cache`` as a model config names it (``None``: paper's).

    Raises:
        ValueError: ``wanted`` names another context than the cache holds.
    """
    manifest = load_manifest(Path(cache), dataset) or {}
    held = default_context(dataset, manifest.get("context"))
    if wanted is not None and default_context(dataset, wanted) != held:
        raise ValueError(f"the model wants road context {wanted!r} but {cache} holds {held!r} scenes")
    return None if held == default_context(dataset) else held


# the ModelConfig fields a fine-tuning takes from its init: the weights' shapes and what they mean
INHERITED_FIELDS = ("hidden", "gnn_layers", "heads", "components", "history_steps", "horizon", "dt",
                    "scale_inputs", "node_output_scale", "input_offset")  # fmt: skip


def init_config(cfg: TrainConfig) -> tuple[ModelConfig, MTPGO | None]:
    """``cfg.model`` with what ``cfg.init``'s network fixes, and that network (``None`` without an init).

    The network fixes :data:`INHERITED_FIELDS` and, unless ``cfg.model`` gives them, the input bounds.

    Raises:
        ValueError: the init is of another data set or motion model.
    """
    if cfg.init is None:
        return cfg.model, None
    model, _ = load_checkpoint(cfg.init)
    for name in ("dataset", "motion"):
        if getattr(model.config, name) != getattr(cfg.model, name):
            raise ValueError(
                f"init {cfg.init} is a {getattr(model.config, name)!r} model, "
                f"the training wants {name} {getattr(cfg.model, name)!r}"
            )
    inherited = {name: getattr(model.config, name) for name in INHERITED_FIELDS}
    bounds = cfg.model.input_bounds or model.config.input_bounds
    return dataclasses.replace(cfg.model, input_bounds=bounds, **inherited), model


def start_session(cfg: TrainConfig, resume: bool = False) -> Session:
    """Load the data and build the model and optimizer, fresh or from ``out/last.pt``.

    Raises:
        FileNotFoundError: the scene cache lacks the dataset's splits.
    """
    world = setup_world()
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    cfg.out_dir.mkdir(parents=True, exist_ok=True)
    last_path = cfg.out_dir / "last.pt"
    train_ds = load_split(Path(cfg.data), cfg.model.dataset, "train")
    val_full = load_split(Path(cfg.data), cfg.model.dataset, "val")
    n_val = len(val_full) if cfg.val_scenes is None else min(cfg.val_scenes, len(val_full))
    sizes = {"train": len(train_ds), "val": len(val_full), "val_used": n_val}

    state: dict[str, Any] | None = None
    init: MTPGO | None = None
    if resume and last_path.is_file():
        state = torch.load(last_path, map_location="cpu", weights_only=True)
        model_config = ModelConfig.from_dict(with_legacy_defaults(state["model_config"]))
        log.info("resuming %s from epoch %d", last_path, state["progress"]["epoch"])
    else:
        wanted, init = init_config(cfg)
        bounds = wanted.input_bounds
        if bounds is None:
            bounds = input_bounds(train_ds, cfg.model.motion, cfg.bound_percentile)
        context = cache_context(Path(cfg.data), cfg.model.dataset, cfg.model.context)
        model_config = dataclasses.replace(wanted, input_bounds=bounds, context=context)
    torch.manual_seed(cfg.seed)
    model = build_model(model_config)
    if state is None and init is not None:
        model.load_state_dict(init.state_dict())
        log.info("weights from %s (%s)", cfg.init, init.config.model_id)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    progress = Progress(planned_epochs=cfg.epochs)
    torch.manual_seed(cfg.seed * 1_000_003 + world.rank)  # teacher-forcing draws differ per rank
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        progress = Progress.from_dict(state["progress"])
        rng = state["rng"]
        torch.set_rng_state(rng[world.rank] if world.rank < len(rng) else rng[0])
    net: torch.nn.Module = (
        DistributedDataParallel(model, find_unused_parameters=True) if world.distributed else model
    )
    kin_weight = cfg.kinematics_weight if model.motion.has_velocity else 0.0
    sampler: DistributedSampler[Any] = DistributedSampler(
        train_ds, num_replicas=world.size, rank=world.rank, shuffle=True, seed=cfg.seed
    )
    now = time.perf_counter()
    return Session(
        cfg=dataclasses.replace(cfg, kinematics_weight=kin_weight),
        requested=cfg,
        world=world,
        train_ds=train_ds,
        val_ds=Subset(val_full, spread(len(val_full), n_val)),
        sizes=sizes,
        model=model,
        net=net,
        opt=opt,
        sampler=sampler,
        progress=progress,
        writer=_tensorboard(cfg.out_dir) if cfg.tensorboard and world.main else None,
        started=now,
        last_save=now,
    )


def _over(session: Session) -> str:
    """Why to stop now (``max_steps``, ``budget``, ``non_finite``), agreed over the ranks; ``""``: go on.

    ``non_finite``: the last :data:`MAX_SKIPPED_IN_A_ROW` steps were all skipped (every batch's loss
    or gradient not finite), so the rest of the budget would change nothing.
    """
    if session.skipped_in_a_row >= MAX_SKIPPED_IN_A_ROW:  # the same on every rank (reduced gradients)
        return "non_finite"
    cfg, steps = session.cfg, session.progress.steps
    hit_steps = cfg.max_steps is not None and steps >= cfg.max_steps
    budget = cfg.max_minutes * 60.0 if cfg.max_minutes is not None else math.inf
    if session.world.broadcast_flag(hit_steps or session.elapsed() > budget):
        return "max_steps" if hit_steps else "budget"
    return ""


def train_epoch(session: Session) -> EpochResult:
    """The optimizer steps of the current epoch from where it stands, until it ends or a stop.

    A stop sets ``session.stop_reason``; ``last.pt`` is also written every ``checkpoint_minutes``.
    """
    cfg, progress, world = session.cfg, session.progress, session.world
    epoch, planned = progress.epoch, progress.planned_epochs
    weights = cfg.schedule(planned).at(epoch)
    lr = cfg.lr_at(epoch, planned)
    for group in session.opt.param_groups:
        group["lr"] = lr
    session.sampler.set_epoch(epoch)
    epoch_indices = list(session.sampler)
    if cfg.epoch_scenes is not None:
        epoch_indices = epoch_indices[: max(1, cfg.epoch_scenes // world.size)]
    indices = epoch_indices[progress.step_in_epoch * cfg.batch_size :]
    loader = make_loader(session.train_ds, cfg.batch_size, sampler=indices, num_workers=cfg.workers)
    result = EpochResult(epoch, planned, lr, weights, {}, 0, len(epoch_indices))
    session.net.train()
    desc = f"{session.model.config.model_id} epoch {epoch + 1}/{planned}"
    bar = tqdm(loader, desc=desc, disable=not world.main, mininterval=2.0, leave=False)
    for batch in bar:
        pred = session.net(batch, teacher_forcing=weights.teacher_forcing)
        loss, parts = training_loss(pred.pi, pred.mean, pred.cov, pred.kin, batch.y, batch.fut_mask, weights)
        session.opt.zero_grad(set_to_none=True)
        bad = "loss" if not torch.isfinite(loss) else ""
        if not bad:
            loss.backward()
            norm = torch.nn.utils.clip_grad_norm_(session.model.parameters(), cfg.grad_clip)
            # a non-finite gradient clipped is still non-finite: one such step makes every weight NaN
            bad = "" if torch.isfinite(norm) else "gradient"
        if bad:
            progress.skipped_steps += 1
            session.skipped_in_a_row += 1
            log.warning("non-finite %s at step %d: skipped", bad, progress.steps)
        else:
            session.opt.step()
            session.skipped_in_a_row = 0
        progress.steps += 1
        progress.step_in_epoch += 1
        result.batches += 1
        for key, value in {"loss": float(loss.detach()), **parts}.items():
            result.sums[key] = result.sums.get(key, 0.0) + value
        bar.set_postfix(loss=f"{float(loss.detach()):.3f}")
        session.stop_reason = _over(session)
        if session.stop_reason:
            break
        if time.perf_counter() - session.last_save > cfg.checkpoint_minutes * 60.0:
            session.save_state()
    bar.close()
    return result


def end_epoch(session: Session, result: EpochResult) -> None:
    """End an epoch: validate, log, keep the best checkpoint, refit the plan and move on.

    Validate (on the main rank), log the ``metrics.csv`` row, keep ``best.pt`` when the validation ADE
    improved, refit the plan to the budget once the epoch is done and move to the next epoch.
    """
    cfg, progress, world = session.cfg, session.progress, session.world
    done = result.done(progress, cfg.batch_size)
    planned, steps_here = result.planned, max(1, result.batches)
    done_frac = progress.step_in_epoch * cfg.batch_size / max(1, result.scenes)
    sums = result.sums
    row: dict[str, float] = {
        "epoch": result.epoch + min(1.0, done_frac), "steps": progress.steps, "lr": result.lr,
        "ewta_k": result.weights.ewta_k or 0, "teacher_forcing": result.weights.teacher_forcing,
        "train_loss": sums.get("loss", math.nan) / steps_here,
        "train_ewta": sums.get("ewta", math.nan) / steps_here,
        "train_nll": sums.get("nll", math.nan) / steps_here,
        "train_kinematics": sums.get("kinematics", math.nan) / steps_here,
        "train_mode": sums.get("mode", math.nan) / steps_here,
    }  # fmt: skip
    if world.main:
        val = evaluate_model(session.model, session.val_ds)["all"]
        row |= {f"val_{k}": val[k] for k in ("ade", "fde", "mr", "apde", "anll", "fnll")}
        row["wall_s"] = session.elapsed()
        progress.history.append(row)
        _write_csv(session.out / "metrics.csv", progress.history)
        if session.writer is not None:
            for key, value in row.items():
                session.writer.add_scalar(key, value, result.epoch + 1)
        if row["val_ade"] < progress.best_val_ade:
            progress.best_val_ade, progress.best_epoch = row["val_ade"], row["epoch"]
            meta = {"training": {"epoch": row["epoch"], "val": val}}
            save_checkpoint(session.out / "best.pt", session.model, meta)
        log.info("epoch %d/%d: loss %.3f, val ADE %.3f, ANLL %.3f (%.0f s)", result.epoch + 1, planned,
                 row["train_loss"], row["val_ade"], row["val_anll"], row["wall_s"])  # fmt: skip
        if done:  # fit the plan to the budget
            ends = [r["wall_s"] for r in progress.history if r["epoch"] == int(r["epoch"])]
            planned = cfg.fit_plan(planned, ends)
    progress.planned_epochs = world.broadcast_int(planned)
    if done:
        progress.epoch = result.epoch + 1
        progress.step_in_epoch = 0
    world.barrier()


def finish(session: Session) -> TrainResult:
    """Write ``train.json``, close the session and say what the run produced."""
    progress, model = session.progress, session.model
    finished = progress.epoch >= progress.planned_epochs
    seconds = round(session.elapsed(), 2)
    summary: dict[str, Any] = {
        "model_id": model.config.model_id,
        "train_config": session.requested.to_dict(),
        "model_config": model.config.to_dict(),
        "input_bounds": [float(v) for v in model.motion.bounds.tolist()],
        "parameters": sum(p.numel() for p in model.parameters() if p.requires_grad),
        "world_size": session.world.size,
        "epochs": progress.epoch,
        "planned_epochs": progress.planned_epochs,
        "steps": progress.steps,
        "skipped_steps": progress.skipped_steps,
        "seconds": seconds,
        "best_epoch": progress.best_epoch,
        "best_val_ade": progress.best_val_ade,
        "finished": finished,
        "stopped": session.stop_reason or "done",
        "data": _data_facts(session.cfg, session.sizes),
        "history": progress.history,
    }
    if session.world.main:
        (session.out / "train.json").write_text(json.dumps(summary, indent=2, default=float))
    if session.writer is not None:
        session.writer.close()
    # The DDP wrapper's reducer holds the process group: drop it first, so that the group is not
    # torn down by a garbage collection at some later point, racing gloo's worker threads.
    session.net = session.model
    gc.collect()
    session.world.close()
    best = session.out / "best.pt"
    return TrainResult(
        best=best if best.is_file() else None,
        last=session.out / "last.pt",
        history=list(progress.history),
        seconds=seconds,
        finished=finished,
        summary=summary,
    )


def train(cfg: TrainConfig, resume: bool = False) -> TrainResult:
    """Train one model (see the module docstring); returns what was written to ``cfg.out``.

    Args:
        cfg: the run configuration.
        resume: continue from ``out/last.pt`` if it exists (its model config wins over ``cfg``'s).

    Raises:
        FileNotFoundError: the scene cache lacks the dataset's splits.
    """
    session = start_session(cfg, resume)
    progress = session.progress
    try:
        while progress.epoch < progress.planned_epochs and not session.stop_reason:
            result = train_epoch(session)
            if result.done(progress, session.cfg.batch_size) or session.stop_reason:
                end_epoch(session, result)  # a stopped run validates its last weights too
            session.save_state()
    except KeyboardInterrupt:
        session.stop_reason = "interrupted"
        session.save_state()
        log.warning("interrupted: state saved to %s (resume with --resume)", session.out / "last.pt")
    return finish(session)


def _tensorboard(out: Path) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as exc:  # tensorboard is an optional extra
        raise ValueError("--tensorboard needs the tensorboard package (pip install tensorboard)") from exc
    return SummaryWriter(str(out / "tb"))
