"""``mtpgo reproduce``: train and evaluate the paper's grid into the model store, then write the report.

The grid is :func:`mtpgo.training.paper.grid`, in priority order. Entries already in the store are
skipped, so the store grows across sessions. Each learned entry is one ``mtpgo train`` subprocess
(one thread) with the per-model wall-clock budget, run ``jobs`` at a time; when it ends, its best
checkpoint is evaluated on the test split in a child process that keeps the training's slot (so
``jobs`` evaluations run side by side, too) and written to the store, and ``docs/results.md`` and its
figures are regenerated.

With ``train_corpus`` (``--train-corpus``) every entry trains on the corpus's training sites instead
(:mod:`mtpgo.data.corpus`, prepared in :data:`mtpgo.data.corpus.CORPUS_CONTEXT`), its test split is
the corpus's ``unseen`` set, and an entry counts as done only when its sidecar says it was trained on
the corpus: a store of standard-data entries is retrained entry by entry.

With ``init_from_store`` (``--init-from-store``) a learned entry starts from the weights of its
checkpoint in the store (fine-tuning, :attr:`TrainConfig.init`), and its sidecar's ``training.init``
says what that checkpoint had been trained on; ``retrain`` (``--retrain``) trains the selected entries
even when the store already holds them as this run would.
"""

from __future__ import annotations

import contextlib
import json
import logging
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from mtpgo.data.cache import load_split
from mtpgo.models.build import load_checkpoint
from mtpgo.models.config import ModelConfig
from mtpgo.paths import DEFAULT_STORE
from mtpgo.training.calibrate import CALIBRATION_SCENES, fit_model_calibration
from mtpgo.training.config import TrainConfig
from mtpgo.training.evaluate import baseline_model, fit_baseline_noise, full_evaluation
from mtpgo.training.generalisation import evaluate_test_sets
from mtpgo.training.paper import GridEntry, grid
from mtpgo.training.report import write_report
from mtpgo.training.standard import DEFAULT_ROOT, cache_dir, ensure_standard
from mtpgo.training.store import entry_paths, read_entry, trained_on_corpus, write_entry

__all__ = ["ReproduceOptions", "reproduce"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReproduceOptions:
    """Options of ``mtpgo reproduce`` (see its ``--help``)."""

    budget_minutes: float = 10.0
    only: str | None = None
    resume: bool = False
    store: Path = DEFAULT_STORE
    data_root: Path = DEFAULT_ROOT
    runs: Path = Path("runs/reproduce")
    jobs: int = 1  # trainings in parallel, one thread each
    batch_size: int = 32  # scenes per step under the budget
    lr: float = 1e-3  # learning rate under the budget
    report_only: bool = False
    entries: tuple[str, ...] = ()
    docs: Path = Path("docs")
    timing_scenes: int = 100
    epoch_scenes: int = 1024
    val_scenes: int = 256
    max_steps: int | None = None  # for tests: cap each training run
    calibration_scenes: int | None = CALIBRATION_SCENES  # scenes each calibration is fitted on at most
    input_offset: bool = True  # ModelConfig.input_offset of the trainings
    epochs: int = 100  # epochs of epoch_scenes scenes each training plans at most (the budget may cut it)
    corpus: Path | None = None  # score each entry on this corpus's unseen and out-of-range test sets
    train_corpus: bool = False  # train on the corpus's training sites; test on its unseen sites
    init_from_store: bool = False  # start each learned entry from its checkpoint in the store
    init_lr: float = 3e-4  # learning rate of a training that starts from the store's checkpoint
    mode_weight: float = 0.0  # TrainConfig.mode_weight of the trainings (0: the paper's losses)
    retrain: bool = False  # train the selected entries even when the store has them
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class _Data:
    """Where the entries of one run train and are tested, and the facts their sidecars record."""

    train: Path  # cache root with the train/val splits
    test: Path  # cache root whose test split is the entry's test split
    facts: dict[str, Any]  # data set -> the data facts of the sidecar
    corpus: bool
    root: Path | None = None  # the corpus folder, where corpus is True

    def calibration(self, dataset: str) -> tuple[Path, str, str]:
        """(cache, split, label) of the scenes an entry of ``dataset`` is calibrated on."""
        if self.root is None:
            return self.train, "val", "val"
        from mtpgo.data.corpus import calibration_split

        return calibration_split(self.root, dataset)

    def done(self, store: Path, model_id: str) -> bool:
        """Whether the store holds ``model_id`` trained on this run's data."""
        sidecar = read_entry(store, model_id)
        return sidecar is not None and (not self.corpus or trained_on_corpus(sidecar))


def _corpus_data(corpus: Path) -> _Data:
    from mtpgo.data.corpus import CORPUS_CONTEXT, corpus_cache

    path = Path(corpus) / "corpus.json"
    if not path.is_file():
        raise ValueError(f"{corpus}: no corpus.json; build the corpus with `mtpgo data corpus` first")
    built = json.loads(path.read_text())
    facts = {
        dataset: {
            "source": "corpus",
            "generator": "mtpgo data corpus",
            "context": CORPUS_CONTEXT[dataset],
            "train": parts.get("train"),
            "test_set": "unseen",
            "test": parts.get("unseen"),
        }
        for dataset, parts in built.items()
    }
    return _Data(corpus_cache(corpus, "train"), corpus_cache(corpus, "unseen"), facts, True, Path(corpus))


def _known(data: _Data, result: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The unseen-site block of a corpus entry, from its own test-split evaluation (no second pass)."""
    if not data.corpus:
        return {}
    scenes = result["evaluation"]["scenes"]
    return {
        "unseen": {"metrics": result["metrics"], "metrics_target": result["metrics_target"], "scenes": scenes}
    }


def _recipe(opts: ReproduceOptions, fine_tuned: bool) -> dict[str, Any]:
    """The run's training recipe; a fine-tuning (a run with ``init.pt``) trains at ``init_lr``."""
    keys = ("budget_minutes", "epochs", "batch_size", "epoch_scenes", "val_scenes")
    recipe = {k: getattr(opts, k) for k in keys} | {"lr": opts.init_lr if fine_tuned else opts.lr}
    return recipe | ({"mode_weight": opts.mode_weight} if opts.mode_weight else {})


def _add_baseline(entry: GridEntry, opts: ReproduceOptions, data: _Data) -> None:
    config = ModelConfig(dataset=entry.dataset, motion=entry.motion, solver=entry.solver)
    start = time.perf_counter()
    sigma, record = fit_baseline_noise(config, load_split(data.train, entry.dataset, "train"))
    model = baseline_model(config, sigma)
    fit_s = time.perf_counter() - start
    result = full_evaluation(model, data.test, "test", timing_scenes=opts.timing_scenes)
    if opts.corpus is not None:  # on the standard data its held-out recordings are the test split
        result["test_sets"] = evaluate_test_sets(model, opts.corpus, data.corpus, known=_known(data, result))
    training = {"data": data.facts.get(entry.dataset), "seconds": round(fit_s, 2), "baseline_noise": record}
    write_entry(opts.store, model, {**result, "training": training, "history": []})
    log.info("store: %s (ADE %.3f)", entry.id, result["metrics"]["ade"])


def _take_init(entry: GridEntry, opts: ReproduceOptions, run: Path) -> None:
    """Copy the store's checkpoint of ``entry`` to ``RUN/init.pt``, its training facts to ``init.json``.

    What it was trained on goes to ``RUN/init.json``; a resumed run keeps the init it has (the store
    may hold its result by now).
    """
    if opts.resume and (run / "init.pt").is_file():
        return
    for name in ("init.pt", "init.json"):
        (run / name).unlink(missing_ok=True)
    checkpoint, _ = entry_paths(opts.store, entry.id)
    sidecar = read_entry(opts.store, entry.id)
    if sidecar is None or not checkpoint.is_file():
        return
    previous = sidecar.get("training") or {}
    keys = ("data", "seconds", "steps", "recipe", "init")
    record = {"model_id": entry.id, **{k: previous[k] for k in keys if k in previous}}
    shutil.copyfile(checkpoint, run / "init.pt")
    (run / "init.json").write_text(json.dumps(record, indent=1) + "\n")


def _train_config(entry: GridEntry, opts: ReproduceOptions, cache: Path, run: Path) -> TrainConfig:
    """The TrainConfig of one grid entry's training (one thread, the per-model budget)."""
    model = ModelConfig(
        dataset=entry.dataset,
        motion=entry.motion,
        solver=entry.solver,
        input_offset=opts.input_offset,
    )
    return TrainConfig(
        model=model,
        data=str(cache),
        out=str(run),
        threads=1,
        max_minutes=opts.budget_minutes,
        epochs=opts.epochs,
        batch_size=opts.batch_size,
        lr=_recipe(opts, (run / "init.pt").is_file())["lr"],
        mode_weight=opts.mode_weight,
        val_scenes=opts.val_scenes,
        epoch_scenes=opts.epoch_scenes,
        max_steps=opts.max_steps,
        init=str(run / "init.pt") if (run / "init.pt").is_file() else None,
    )


def _train_command(entry: GridEntry, opts: ReproduceOptions, cache: Path, run: Path) -> list[str]:
    """``mtpgo train --config RUN/train_config.json`` (the file written here) for one grid entry."""
    run.mkdir(parents=True, exist_ok=True)
    path = run / "train_config.json"
    path.write_text(json.dumps(_train_config(entry, opts, cache, run).to_dict(), indent=1) + "\n")
    # --no-calibrate: _finish fits the calibration, on the scenes of _Data.calibration
    cmd = [sys.executable, "-m", "mtpgo.cli", "train", "--config", str(path), "--no-calibrate"]
    return [*cmd, "--resume"] if opts.resume else cmd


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


def _stored_since(store: Path, model_id: str, since: float) -> bool:
    """Whether ``model_id`` entered the store after ``since`` (a ``time.time()``).

    Another ``reproduce`` process finished it while this one ran (its claim ended with it): even with
    ``--retrain`` it is not trained again.
    """
    _, sidecar = entry_paths(store, model_id)
    return sidecar.is_file() and sidecar.stat().st_mtime > since


def _finish(entry: GridEntry, opts: ReproduceOptions, data: _Data, run: Path) -> bool:
    summary_path, best = run / "train.json", run / "best.pt"
    if not (summary_path.is_file() and best.is_file()):
        log.error("%s: training left no best checkpoint (see %s)", entry.id, run / "train.log")
        return False
    summary = json.loads(summary_path.read_text())
    model, _ = load_checkpoint(best)
    torch.set_num_threads(1)
    cache, split, label = data.calibration(entry.dataset)
    scenes = load_split(cache, entry.dataset, split, model.config.reads_context)
    model.calibration = fit_model_calibration(model, scenes, label, max_scenes=opts.calibration_scenes)
    result = full_evaluation(model, data.test, "test", timing_scenes=opts.timing_scenes)
    if opts.corpus is not None:
        result["test_sets"] = evaluate_test_sets(model, opts.corpus, data.corpus, known=_known(data, result))
    history = summary.pop("history", [])
    training = {k: summary[k] for k in ("epochs", "planned_epochs", "steps", "seconds", "best_epoch",
                                        "best_val_ade", "finished", "stopped", "world_size")}  # fmt: skip
    training |= {
        "recipe": _recipe(opts, (run / "init.pt").is_file()),
        "train_config": summary["train_config"],
        "data": data.facts.get(entry.dataset),
    }
    if (run / "init.json").is_file():
        training["init"] = json.loads((run / "init.json").read_text())
    keep = ("epoch", "steps", "wall_s", "val_ade", "val_fde", "val_anll", "train_loss")
    write_entry(
        opts.store,
        model,
        {**result, "training": training, "history": [{k: r.get(k) for k in keep} for r in history]},
    )
    log.info("store: %s (ADE %.3f after %d steps)", entry.id, result["metrics"]["ade"], summary["steps"])
    return True


def _report(opts: ReproduceOptions) -> None:
    """Rewrite the results; the highD breakdown reads the given corpus, else the default one if built."""
    from mtpgo.data.corpus import DEFAULT_CORPUS_ROOT

    write_report(opts.store, opts.docs, opts.data_root, opts.corpus or DEFAULT_CORPUS_ROOT)


def reproduce(opts: ReproduceOptions) -> int:
    """Run the grid (see the module docstring); returns 0 when every selected entry is in the store."""
    if opts.report_only:
        _report(opts)
        return 0
    if opts.train_corpus:
        if opts.corpus is None:
            raise ValueError("training on the corpus needs --corpus")
        data = _corpus_data(opts.corpus)
    else:
        standard = ensure_standard(root=opts.data_root)
        data = _Data(cache_dir(opts.data_root), cache_dir(opts.data_root), standard, False)
    started = time.time()
    todo = [e for e in grid(opts.only) if opts.retrain or not data.done(opts.store, e.id)]
    if opts.entries:
        todo = [e for e in todo if e.id in opts.entries]
    log.info("reproduce: %d entries to do: %s", len(todo), ", ".join(e.id for e in todo))
    baselines = [e for e in todo if not e.learned]
    for entry in baselines:
        _add_baseline(entry, opts, data)
    queue = [e for e in todo if e.learned]
    if baselines or not queue:  # else written after each training (it evaluates checkpoints: ~1 min)
        _report(opts)
    with _sigterm_as_exit():
        return _run_queue(queue, opts, data, started)


STOP_WAIT_S = 10.0  # after SIGTERM, how long a child may take before it is killed


@dataclass(frozen=True)
class _Child:
    """A training subprocess or an evaluation process of one entry."""

    entry: GridEntry
    run: Path
    evaluating: bool
    proc: subprocess.Popen[bytes] | multiprocessing.process.BaseProcess

    def poll(self) -> int | None:
        """``None`` while it runs, then its exit code."""
        return self.proc.poll() if isinstance(self.proc, subprocess.Popen) else self.proc.exitcode

    def _wait(self, timeout: float | None) -> bool:
        """Whether it ended within ``timeout`` seconds (``None``: wait for it)."""
        if isinstance(self.proc, subprocess.Popen):
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                return False
            return True
        self.proc.join(timeout)
        return self.proc.exitcode is not None

    def stop(self) -> None:
        """Terminate it (killed after :data:`STOP_WAIT_S`) and reap it."""
        self.proc.terminate()
        if not self._wait(STOP_WAIT_S):
            self.proc.kill()
            self._wait(None)


@contextlib.contextmanager
def _sigterm_as_exit() -> Iterator[None]:
    """Turn SIGTERM into ``SystemExit`` in the main thread, so that ``finally`` blocks stop the children.

    Without it ``kill PID`` ends ``mtpgo reproduce`` at once and leaves its trainings running.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def leave(signum: int, frame: object) -> None:  # noqa: ARG001
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second one must not cut the clean-up short
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, leave)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run_queue(queue: list[GridEntry], opts: ReproduceOptions, data: _Data, started: float) -> int:
    """Train and evaluate ``queue``, ``opts.jobs`` at a time; whatever ends this stops the children."""
    running: list[_Child] = []
    failed = 0
    try:
        while queue or running:
            while queue and len(running) < max(1, opts.jobs):
                entry = queue.pop(0)
                run = opts.runs / entry.dataset / f"{entry.motion}-{entry.solver}"
                run.mkdir(parents=True, exist_ok=True)
                if (
                    (not opts.retrain and data.done(opts.store, entry.id))
                    or _stored_since(opts.store, entry.id, started)
                    or not _claim(run)
                ):
                    log.info("%s: in the store or claimed by another reproduce process; skipped", entry.id)
                    continue
                if opts.init_from_store:
                    _take_init(entry, opts, run)
                with (run / "train.log").open("ab") as logf:
                    cmd = _train_command(entry, opts, data.train, run)
                    proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT)
                    running.append(_Child(entry, run, False, proc))
                log.info("training %s (pid %d, budget %.1f min)", entry.id, proc.pid, opts.budget_minutes)
            time.sleep(2.0)
            for child in list(running):
                code = child.poll()
                if code is None:
                    continue
                running.remove(child)
                if not child.evaluating and code == 0:  # the evaluation takes over the training's slot
                    running.append(_evaluation(child.entry, opts, data, child.run))
                    log.info("evaluating %s (pid %s)", child.entry.id, running[-1].proc.pid)
                    continue
                if code != 0:
                    failed += 1
                    what = "evaluation" if child.evaluating else "training"
                    log.error("%s failed (%s exit %s)", child.entry.id, what, code)
                _report(opts)
    finally:
        for child in running:
            what = "evaluation" if child.evaluating else "training"
            log.warning("reproduce stops: ending the %s of %s", what, child.entry.id)
            child.stop()
    return 1 if failed else 0


def _evaluation(entry: GridEntry, opts: ReproduceOptions, data: _Data, run: Path) -> _Child:
    """Start :func:`_finish` of ``entry`` in a fresh (spawned) process, which logs as this one does."""
    level = logging.getLogger().getEffectiveLevel()
    proc = multiprocessing.get_context("spawn").Process(
        target=_finish_child, args=(entry, opts, data, run, level), name=f"evaluate {entry.id}"
    )
    proc.start()
    return _Child(entry, run, True, proc)


def _finish_child(entry: GridEntry, opts: ReproduceOptions, data: _Data, run: Path, level: int) -> None:
    from mtpgo.cli import LOG_FORMAT

    logging.basicConfig(level=level, format=LOG_FORMAT)
    sys.exit(0 if _finish(entry, opts, data, run) else 1)
