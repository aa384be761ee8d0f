"""The training loop of ``mtpgo train``: the paper's procedure, resumable, budgeted, DDP-ready.

Per epoch ``e`` of ``E`` planned: learning rate :meth:`TrainConfig.lr_at`, loss weights from
:meth:`TrainConfig.schedule` (EWTA warm-up, then mixture NLL + speed/yaw supervision, teacher forcing
decaying early), Adam steps with gradient-norm clipping, then validation (ADE/FDE/MR/ANLL/FNLL over the
first ``val_scenes`` validation scenes), a row of ``metrics.csv``, ``best.pt`` when the validation ADE
improves (the selection criterion) and ``last.pt`` (weights, optimizer, RNG states, progress), from
which ``resume=True`` continues bit-for-bit. Shuffling is a seeded permutation per epoch
(``DistributedSampler(seed=seed)`` + ``set_epoch``), so a resumed run sees the same batches.
"""

from __future__ import annotations

import csv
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
from torch_geometric.loader import DataLoader
from tqdm import tqdm

from mtpgo.data.cache import load_manifest, load_split
from mtpgo.models.build import build_model, save_checkpoint, with_legacy_defaults
from mtpgo.models.config import ModelConfig
from mtpgo.models.losses import training_loss
from mtpgo.models.predictor import MTPGO
from mtpgo.training.bounds import input_bounds
from mtpgo.training.config import TrainConfig
from mtpgo.training.distributed import setup_world
from mtpgo.training.evaluate import evaluate_model

__all__ = ["CSV_COLUMNS", "TrainResult", "train"]

log = logging.getLogger(__name__)

CSV_COLUMNS = (
    "epoch", "steps", "wall_s", "lr", "ewta_k", "teacher_forcing", "train_loss", "train_ewta", "train_nll",
    "train_kinematics", "val_ade", "val_fde", "val_mr", "val_apde", "val_anll", "val_fnll",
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


def _write_csv(path: Path, history: list[dict[str, float]]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(history)


def _data_facts(cfg: TrainConfig, sizes: dict[str, int]) -> dict[str, Any]:
    manifest = load_manifest(Path(cfg.data), cfg.dataset) or {}
    facts: dict[str, Any] = {"cache": str(cfg.data), "samples": sizes, "key": manifest.get("key")}
    facts["recordings"] = manifest.get("recordings")
    standard = Path(cfg.data).parent / "standard.json"
    if standard.is_file():  # written by mtpgo.training.standard next to the cache
        facts["generator"] = json.loads(standard.read_text()).get(cfg.dataset)
    return facts


def train(cfg: TrainConfig, resume: bool = False) -> TrainResult:
    """Train one model (see the module docstring); returns what was written to ``cfg.out``.

    Args:
        cfg: the run configuration.
        resume: continue from ``out/last.pt`` if it exists (its model config wins over ``cfg``'s).

    Raises:
        FileNotFoundError: the scene cache lacks the dataset's splits.
    """
    world = setup_world()
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    out = cfg.out_dir
    out.mkdir(parents=True, exist_ok=True)
    last_path, best_path, csv_path = out / "last.pt", out / "best.pt", out / "metrics.csv"
    train_ds = load_split(Path(cfg.data), cfg.dataset, "train")
    val_full = load_split(Path(cfg.data), cfg.dataset, "val")
    n_val = len(val_full) if cfg.val_scenes is None else min(cfg.val_scenes, len(val_full))
    val_ds = Subset(val_full, range(n_val))
    sizes = {"train": len(train_ds), "val": len(val_full), "val_used": n_val}

    state: dict[str, Any] | None = None
    if resume and last_path.is_file():
        state = torch.load(last_path, map_location="cpu", weights_only=True)
        model_config = ModelConfig.from_dict(with_legacy_defaults(state["model_config"]))
        log.info("resuming %s from epoch %d", last_path, state["progress"]["epoch"])
    else:
        bounds = input_bounds(train_ds, cfg.motion, cfg.bound_percentile)
        model_config = ModelConfig(
            dataset=cfg.dataset,
            motion=cfg.motion,
            solver=cfg.solver,
            hidden=cfg.hidden,
            components=cfg.components,
            input_bounds=bounds,
            gnn=cfg.gnn,
            scale_inputs=cfg.scale_inputs,
            input_offset=cfg.input_offset,
        )
    torch.manual_seed(cfg.seed)
    model = build_model(model_config)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    progress: dict[str, Any] = {
        "epoch": 0, "step_in_epoch": 0, "steps": 0, "seconds": 0.0, "planned_epochs": cfg.epochs,
        "best_val_ade": math.inf, "best_epoch": -1, "history": [], "skipped_steps": 0,
    }  # fmt: skip
    torch.manual_seed(cfg.seed * 1_000_003 + world.rank)  # teacher-forcing draws differ per rank
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        progress = state["progress"]
        rng = state["rng"]
        torch.set_rng_state(rng[world.rank] if world.rank < len(rng) else rng[0])
    net: torch.nn.Module = (
        DistributedDataParallel(model, find_unused_parameters=True) if world.distributed else model
    )
    kin_weight = cfg.kinematics_weight if model.motion.has_velocity else 0.0
    cfg_eff = TrainConfig.from_dict(cfg.to_dict() | {"kinematics_weight": kin_weight})
    sampler: DistributedSampler[Any] = DistributedSampler(
        train_ds, num_replicas=world.size, rank=world.rank, shuffle=True, seed=cfg.seed
    )
    writer = _tensorboard(out) if cfg.tensorboard and world.main else None

    session_start = time.perf_counter()
    base_seconds = float(progress["seconds"])
    last_save = session_start
    budget = cfg.max_minutes * 60.0 if cfg.max_minutes is not None else math.inf

    def elapsed() -> float:
        return base_seconds + time.perf_counter() - session_start

    def save_state() -> None:
        rng_states = world.gather(torch.get_rng_state())
        if world.main:
            progress["seconds"] = elapsed()
            _save_last(last_path, model, opt, progress, rng_states)

    stop_reason = ""
    try:
        while progress["epoch"] < progress["planned_epochs"] and not stop_reason:
            epoch, planned = int(progress["epoch"]), int(progress["planned_epochs"])
            weights = cfg_eff.schedule(planned).at(epoch)
            lr = cfg.lr_at(epoch, planned)
            for group in opt.param_groups:
                group["lr"] = lr
            sampler.set_epoch(epoch)
            epoch_indices = list(sampler)
            if cfg.epoch_scenes is not None:
                epoch_indices = epoch_indices[: max(1, cfg.epoch_scenes // world.size)]
            indices = epoch_indices[int(progress["step_in_epoch"]) * cfg.batch_size :]
            loader = DataLoader(train_ds, batch_size=cfg.batch_size, sampler=indices, num_workers=cfg.workers)
            sums: dict[str, float] = {}
            n_batches = 0
            net.train()
            desc = f"{model_config.model_id} epoch {epoch + 1}/{planned}"
            bar = tqdm(loader, desc=desc, disable=not world.main, mininterval=2.0, leave=False)
            for batch in bar:
                pred = net(batch, teacher_forcing=weights.teacher_forcing)
                loss, parts = training_loss(
                    pred.pi, pred.mean, pred.cov, pred.kin, batch.y, batch.fut_mask, weights
                )
                opt.zero_grad(set_to_none=True)
                if torch.isfinite(loss):
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                    opt.step()
                else:
                    progress["skipped_steps"] += 1
                    log.warning("non-finite loss at step %d: skipped", progress["steps"])
                progress["steps"] += 1
                progress["step_in_epoch"] += 1
                n_batches += 1
                for key, value in {"loss": float(loss.detach()), **parts}.items():
                    sums[key] = sums.get(key, 0.0) + value
                bar.set_postfix(loss=f"{float(loss.detach()):.3f}")
                over = (
                    cfg.max_steps is not None and progress["steps"] >= cfg.max_steps
                ) or elapsed() > budget
                if world.broadcast_flag(over):
                    stop_reason = (
                        "max_steps"
                        if cfg.max_steps is not None and progress["steps"] >= cfg.max_steps
                        else "budget"
                    )
                    break
                if time.perf_counter() - last_save > cfg.checkpoint_minutes * 60.0:
                    save_state()
                    last_save = time.perf_counter()
            bar.close()
            epoch_done = progress["step_in_epoch"] * cfg.batch_size >= len(epoch_indices)
            if epoch_done or stop_reason:  # a stopped run validates its last weights too
                steps_here = max(1, n_batches)
                done_frac = progress["step_in_epoch"] * cfg.batch_size / max(1, len(epoch_indices))
                row: dict[str, float] = {
                    "epoch": epoch + min(1.0, done_frac), "steps": progress["steps"], "lr": lr,
                    "ewta_k": weights.ewta_k or 0, "teacher_forcing": weights.teacher_forcing,
                    "train_loss": sums.get("loss", math.nan) / steps_here,
                    "train_ewta": sums.get("ewta", math.nan) / steps_here,
                    "train_nll": sums.get("nll", math.nan) / steps_here,
                    "train_kinematics": sums.get("kinematics", math.nan) / steps_here,
                }  # fmt: skip
                if world.main:
                    val = evaluate_model(model, val_ds)["all"]
                    row |= {f"val_{k}": val[k] for k in ("ade", "fde", "mr", "apde", "anll", "fnll")}
                    row["wall_s"] = elapsed()
                    progress["history"].append(row)
                    _write_csv(csv_path, progress["history"])
                    if writer is not None:
                        for key, value in row.items():
                            writer.add_scalar(key, value, epoch + 1)
                    if row["val_ade"] < progress["best_val_ade"]:
                        progress["best_val_ade"], progress["best_epoch"] = row["val_ade"], row["epoch"]
                        save_checkpoint(best_path, model, {"training": {"epoch": row["epoch"], "val": val}})
                    log.info("epoch %d/%d: loss %.3f, val ADE %.3f, ANLL %.3f (%.0f s)", epoch + 1, planned,
                             row["train_loss"], row["val_ade"], row["val_anll"], row["wall_s"])  # fmt: skip
                    if epoch_done:  # fit the plan to the budget
                        ends = [r["wall_s"] for r in progress["history"] if r["epoch"] == int(r["epoch"])]
                        planned = cfg.fit_plan(planned, ends)
                progress["planned_epochs"] = world.broadcast_int(planned)
                if epoch_done:
                    progress["epoch"] = epoch + 1
                    progress["step_in_epoch"] = 0
                world.barrier()
            save_state()
            last_save = time.perf_counter()
    except KeyboardInterrupt:
        stop_reason = "interrupted"
        save_state()
        log.warning("interrupted: state saved to %s (resume with --resume)", last_path)
    finished = progress["epoch"] >= progress["planned_epochs"]
    summary = {
        "model_id": model_config.model_id,
        "train_config": cfg.to_dict(),
        "model_config": model.config.to_dict(),
        "input_bounds": [float(v) for v in model.motion.bounds.tolist()],
        "parameters": sum(p.numel() for p in model.parameters() if p.requires_grad),
        "world_size": world.size,
        "epochs": progress["epoch"],
        "planned_epochs": progress["planned_epochs"],
        "steps": progress["steps"],
        "skipped_steps": progress["skipped_steps"],
        "seconds": round(elapsed(), 2),
        "best_epoch": progress["best_epoch"],
        "best_val_ade": progress["best_val_ade"],
        "finished": finished,
        "stopped": stop_reason or "done",
        "data": _data_facts(cfg, sizes),
        "history": progress["history"],
    }
    if world.main:
        (out / "train.json").write_text(json.dumps(summary, indent=2, default=float))
    if writer is not None:
        writer.close()
    world.barrier()
    world.close()
    return TrainResult(
        best=best_path if best_path.is_file() else None,
        last=last_path,
        history=list(progress["history"]),
        seconds=float(summary["seconds"]),
        finished=finished,
        summary=summary,
    )


def _tensorboard(out: Path) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as exc:  # tensorboard is an optional extra
        raise ValueError("--tensorboard needs the tensorboard package (pip install tensorboard)") from exc
    return SummaryWriter(str(out / "tb"))
