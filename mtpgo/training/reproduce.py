"""``mtpgo reproduce``: train and evaluate the paper's grid into the model store, then write the report.

The grid (:func:`grid`) is Table II (every motion model with RK4 on both data sets, plus the baselines CV, CA,
CTRV and CTRA)
and Table III (ST, 2XI and NODE2 with EF, Heun, RK3, RK4, DOPRI5 and Adams on rounD), in priority
order: the baselines (seconds each), rounD RK4 for 2XI, ST, NODE2, 1XI, then the same on highD, then
the other RK4 models, then the other solvers. Entries already in the store are skipped, so the store
grows across sessions. Each learned entry is one ``mtpgo train`` subprocess (one thread) with the
per-model wall-clock budget, run ``jobs`` at a time; when it ends, its best checkpoint is evaluated on
the test split and written to the store, and ``docs/results.md`` and its figures are regenerated.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import torch

from mtpgo.data.cache import load_split
from mtpgo.models.build import load_checkpoint
from mtpgo.models.config import ModelConfig
from mtpgo.models.motion import BASELINE_MOTION_MODELS, LEARNED_MOTION_MODELS
from mtpgo.training.evaluate import baseline_model, fit_baseline_noise, full_evaluation
from mtpgo.training.generalisation import evaluate_test_sets
from mtpgo.training.standard import cache_dir, ensure_standard
from mtpgo.training.store import read_entry, write_entry

__all__ = ["GridEntry", "ReproduceOptions", "grid", "reproduce"]

log = logging.getLogger(__name__)

TABLE3_MOTIONS: Final[tuple[str, ...]] = ("st", "2xi", "node2")
TABLE3_SOLVERS: Final[tuple[str, ...]] = ("ef", "heun", "rk3", "rk4", "dopri5", "adams")
BASELINES: Final[tuple[str, ...]] = tuple(BASELINE_MOTION_MODELS)  # cv ca ctrv ctra
_FIRST: Final[tuple[str, ...]] = ("2xi", "st", "node2", "1xi")  # most important learned models
_SOLVER_ORDER: Final[tuple[str, ...]] = ("heun", "ef", "rk3", "adams", "dopri5")


@dataclass(frozen=True)
class GridEntry:
    """One cell of the paper's grid."""

    dataset: str
    motion: str
    solver: str

    @property
    def id(self) -> str:
        """The model id ``<dataset>/<motion>-<solver>``."""
        return f"{self.dataset}/{self.motion}-{self.solver}"

    @property
    def learned(self) -> bool:
        """Whether it needs training."""
        return self.motion not in BASELINES


def grid(only: str | None = None) -> list[GridEntry]:
    """The grid in priority order (``only``: ``table2``, ``table3`` or ``None`` for both).

    Raises:
        ValueError: unknown ``only``.
    """
    if only not in (None, "table2", "table3"):
        raise ValueError(f"unknown table {only!r}; valid: table2, table3")
    learned = list(LEARNED_MOTION_MODELS)
    rest = [m for m in learned if m not in _FIRST]
    t2 = [GridEntry(d, m, "rk4") for d in ("highd", "round") for m in BASELINES]
    t2 += [GridEntry(d, m, "rk4") for d in ("round", "highd") for m in _FIRST]
    t2 += [GridEntry(d, m, "rk4") for d in ("round", "highd") for m in rest]
    t3 = [GridEntry("round", m, s) for s in _SOLVER_ORDER for m in TABLE3_MOTIONS]
    if only == "table2":
        return t2
    if only == "table3":
        return [GridEntry("round", m, "rk4") for m in TABLE3_MOTIONS] + t3
    return t2 + t3


@dataclass(frozen=True)
class ReproduceOptions:
    """Options of ``mtpgo reproduce`` (see its ``--help``)."""

    budget_minutes: float = 10.0
    only: str | None = None
    resume: bool = False
    store: Path = Path("models/store")
    data_root: Path = Path("data_cache/standard")
    runs: Path = Path("runs/reproduce")
    jobs: int = 1
    batch_size: int = 32
    lr: float = 1e-3
    report_only: bool = False
    entries: tuple[str, ...] = ()
    docs: Path = Path("docs")
    timing_scenes: int = 100
    epoch_scenes: int = 1024
    val_scenes: int = 256
    max_steps: int | None = None  # for tests: cap each training run
    gnn: str = "dense"  # GAT+ implementation of the trainings (same model either way)
    input_offset: bool = True  # ModelConfig.input_offset of the trainings
    epochs: int = 100  # epochs of epoch_scenes scenes each training plans at most (the budget may cut it)
    corpus: Path | None = None  # score each entry on this corpus's unseen and out-of-range test sets
    extra: dict[str, Any] = field(default_factory=dict)


def _recipe(opts: ReproduceOptions) -> dict[str, Any]:
    keys = ("budget_minutes", "epochs", "batch_size", "lr", "epoch_scenes", "val_scenes")
    return {k: getattr(opts, k) for k in keys}


def _add_baseline(entry: GridEntry, opts: ReproduceOptions, cache: Path, standard: dict[str, Any]) -> None:
    config = ModelConfig(dataset=entry.dataset, motion=entry.motion, solver=entry.solver)
    start = time.perf_counter()
    sigma, record = fit_baseline_noise(config, load_split(cache, entry.dataset, "train"))
    model = baseline_model(config, sigma)
    fit_s = time.perf_counter() - start
    result = full_evaluation(model, cache, "test", timing_scenes=opts.timing_scenes)
    if opts.corpus is not None:  # trained on the standard data: its held-out recordings are the test split
        result["test_sets"] = evaluate_test_sets(model, opts.corpus)
    training = {"data": standard.get(entry.dataset), "seconds": round(fit_s, 2), "baseline_noise": record}
    write_entry(opts.store, model, {**result, "training": training, "history": []})
    log.info("store: %s (ADE %.3f)", entry.id, result["metrics"]["ade"])


def _train_command(entry: GridEntry, opts: ReproduceOptions, cache: Path, run: Path) -> list[str]:
    cmd = [sys.executable, "-m", "mtpgo.cli", "train", "--dataset", entry.dataset, "--motion", entry.motion]
    cmd += ["--solver", entry.solver, "--data", str(cache), "--out", str(run), "--threads", "1"]
    cmd += ["--max-minutes", str(opts.budget_minutes), "--epochs", str(opts.epochs)]
    cmd += ["--batch-size", str(opts.batch_size)]
    cmd += [
        "--lr",
        str(opts.lr),
        "--val-scenes",
        str(opts.val_scenes),
        "--epoch-scenes",
        str(opts.epoch_scenes),
    ]
    cmd += ["--gnn", opts.gnn]
    if not opts.input_offset:
        cmd.append("--no-input-offset")
    if opts.max_steps is not None:
        cmd += ["--max-steps", str(opts.max_steps)]
    if opts.resume:
        cmd.append("--resume")
    return cmd


def _claim(run: Path) -> bool:
    """Mark ``run`` as ours unless a live process (another ``mtpgo reproduce``) holds it."""
    lock = run / "claim.pid"
    if lock.is_file():
        try:
            pid = int(lock.read_text())
            if pid != os.getpid():
                os.kill(pid, 0)  # raises if that process is gone
                return False
        except (ValueError, ProcessLookupError):
            pass
    lock.write_text(str(os.getpid()))
    return True


def _finish(
    entry: GridEntry, opts: ReproduceOptions, cache: Path, run: Path, standard: dict[str, Any]
) -> bool:
    summary_path, best = run / "train.json", run / "best.pt"
    if not (summary_path.is_file() and best.is_file()):
        log.error("%s: training left no best checkpoint (see %s)", entry.id, run / "train.log")
        return False
    summary = json.loads(summary_path.read_text())
    model, _ = load_checkpoint(best)
    torch.set_num_threads(1)
    result = full_evaluation(model, cache, "test", timing_scenes=opts.timing_scenes)
    if opts.corpus is not None:
        result["test_sets"] = evaluate_test_sets(model, opts.corpus)
    history = summary.pop("history", [])
    training = {k: summary[k] for k in ("epochs", "planned_epochs", "steps", "seconds", "best_epoch",
                                        "best_val_ade", "finished", "stopped", "world_size")}  # fmt: skip
    training |= {
        "recipe": _recipe(opts),
        "train_config": summary["train_config"],
        "data": standard.get(entry.dataset),
    }
    keep = ("epoch", "steps", "wall_s", "val_ade", "val_fde", "val_anll", "train_loss")
    write_entry(
        opts.store,
        model,
        {**result, "training": training, "history": [{k: r.get(k) for k in keep} for r in history]},
    )
    log.info("store: %s (ADE %.3f after %d steps)", entry.id, result["metrics"]["ade"], summary["steps"])
    return True


def reproduce(opts: ReproduceOptions) -> int:
    """Run the grid (see the module docstring); returns 0 when every selected entry is in the store."""
    from mtpgo.training.report import write_report

    cache = cache_dir(opts.data_root)
    if opts.report_only:
        write_report(opts.store, opts.docs, opts.data_root)
        return 0
    standard = ensure_standard(root=opts.data_root)
    todo = [e for e in grid(opts.only) if read_entry(opts.store, e.id) is None]
    if opts.entries:
        todo = [e for e in todo if e.id in opts.entries]
    log.info("reproduce: %d entries to do: %s", len(todo), ", ".join(e.id for e in todo))
    baselines = [e for e in todo if not e.learned]
    for entry in baselines:
        _add_baseline(entry, opts, cache, standard)
    queue = [e for e in todo if e.learned]
    if baselines or not queue:  # else written after each training (it evaluates checkpoints: ~1 min)
        write_report(opts.store, opts.docs, opts.data_root)
    running: list[tuple[GridEntry, subprocess.Popen[bytes], Path]] = []
    failed = 0
    while queue or running:
        while queue and len(running) < max(1, opts.jobs):
            entry = queue.pop(0)
            run = opts.runs / entry.dataset / f"{entry.motion}-{entry.solver}"
            run.mkdir(parents=True, exist_ok=True)
            if read_entry(opts.store, entry.id) is not None or not _claim(run):
                log.info("%s: in the store or claimed by another reproduce process; skipped", entry.id)
                continue
            with (run / "train.log").open("ab") as logf:
                proc = subprocess.Popen(
                    _train_command(entry, opts, cache, run), stdout=logf, stderr=subprocess.STDOUT
                )
            log.info("training %s (pid %d, budget %.1f min)", entry.id, proc.pid, opts.budget_minutes)
            running.append((entry, proc, run))
        time.sleep(2.0)
        for item in list(running):
            entry, proc, run = item
            if proc.poll() is None:
                continue
            running.remove(item)
            if proc.returncode != 0 or not _finish(entry, opts, cache, run, standard):
                failed += 1
                log.error("%s failed (exit %s)", entry.id, proc.returncode)
            write_report(opts.store, opts.docs, opts.data_root)
    return 1 if failed else 0
