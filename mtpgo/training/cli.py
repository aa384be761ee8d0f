"""``mtpgo train``, ``mtpgo evaluate`` and ``mtpgo reproduce``.

One module registers the three subcommands; :func:`register` is idempotent because the top-level
``SUBCOMMANDS`` table lists this module once per subcommand.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mtpgo.models.motion import BASELINE_MOTION_MODELS, LEARNED_MOTION_MODELS
from mtpgo.models.solvers import SOLVERS
from mtpgo.scene import DATASETS

if TYPE_CHECKING:
    from mtpgo.models.predictor import MTPGO

__all__ = ["register"]

log = logging.getLogger(__name__)

# the ModelConfig fields `mtpgo train` sets; the others keep their defaults (the bounds: from the data)
_MODEL_FLAGS = ("dataset", "motion", "solver", "hidden", "components", "scale_inputs", "input_offset")


def _train_flags() -> list[str]:
    """Every TrainConfig field but the model: each is a flag of ``mtpgo train``."""
    from mtpgo.training.config import TrainConfig

    return [f.name for f in dataclasses.fields(TrainConfig) if f.name != "model"]


def _train_config(args: argparse.Namespace) -> Any:
    """The TrainConfig of ``mtpgo train``'s flags.

    ``--config``'s file with the given flags over it, or the flags over the dataclass defaults.

    Raises:
        ValueError: a bad ``--config`` file or flag value, or neither ``--config`` nor
            ``--dataset``/``--motion`` given.
    """
    from mtpgo.models.config import ModelConfig
    from mtpgo.training.args import given
    from mtpgo.training.config import TrainConfig
    from mtpgo.training.standard import cache_dir

    model_kw = given(args, _MODEL_FLAGS)
    train_kw = given(args, _train_flags())
    if train_kw.get("val_scenes") == 0:  # the flag's "0: all"
        train_kw["val_scenes"] = None
    if args.config is not None:
        try:
            base = TrainConfig.from_dict(json.loads(Path(args.config).read_text()))
        except (OSError, json.JSONDecodeError, TypeError, ValueError) as exc:
            raise ValueError(f"--config {args.config}: {exc}") from exc
        model = dataclasses.replace(base.model, **model_kw)
        return dataclasses.replace(base, model=model, **train_kw)
    missing = [f"--{name}" for name in ("dataset", "motion") if name not in model_kw]
    if missing:
        raise ValueError(f"the following arguments are required: {', '.join(missing)} (or --config FILE)")
    model = ModelConfig(**model_kw)
    train_kw.setdefault("data", str(cache_dir()))
    train_kw.setdefault("out", str(Path("runs") / model.dataset / f"{model.motion}-{model.solver}"))
    return TrainConfig(model=model, **train_kw)


def _train(args: argparse.Namespace) -> int:
    from mtpgo.training.trainer import train

    try:
        cfg = _train_config(args)
    except (TypeError, ValueError) as exc:
        print(f"mtpgo train: {exc}", file=sys.stderr)
        return 2
    result = train(cfg, resume=args.resume)
    if int(os.environ.get("RANK", "0")) == 0:
        if args.calibrate and result.best is not None:
            from mtpgo.training.calibrate import calibrate_checkpoint

            calibrate_checkpoint(result.best, Path(cfg.data))  # on the whole val split
        last = result.history[-1] if result.history else {}
        print(
            json.dumps(
                {
                    "best": str(result.best) if result.best else None,
                    "finished": result.finished,
                    "epochs": result.summary["epochs"],
                    "steps": result.summary["steps"],
                    "seconds": result.seconds,
                    "val_ade": last.get("val_ade"),
                }
            )
        )
    return 0 if result.finished or result.summary["stopped"] in ("budget", "max_steps") else 130


def _evaluate(args: argparse.Namespace) -> int:
    import torch

    from mtpgo.data.cache import load_split
    from mtpgo.data.corpus import corpus_cache
    from mtpgo.models.build import load_checkpoint
    from mtpgo.models.config import ModelConfig
    from mtpgo.training.calibration_report import format_uncertainty
    from mtpgo.training.evaluate import (
        EVAL_BATCH_SIZE,
        baseline_model,
        fit_baseline_noise,
        format_metrics,
        full_evaluation,
    )

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    if (args.checkpoint is None) == (args.baseline is None):
        choices = "|".join(BASELINE_MOTION_MODELS)
        print(f"mtpgo evaluate: give a CHECKPOINT or --baseline {choices} (with --dataset)", file=sys.stderr)
        return 2
    fitted = None
    if args.checkpoint is not None:
        model, _ = load_checkpoint(args.checkpoint)
    else:
        if args.dataset is None:
            print("mtpgo evaluate --baseline needs --dataset highd|round", file=sys.stderr)
            return 2
        config = ModelConfig(dataset=args.dataset, motion=args.baseline, solver=args.solver)
        fit_data = Path(args.fit_data or (corpus_cache(args.corpus, "train") if args.corpus else args.data))
        try:
            sigma, fitted = fit_baseline_noise(config, load_split(fit_data, args.dataset, "train"))
        except (ValueError, FileNotFoundError) as exc:
            print(f"mtpgo evaluate: error: {exc}", file=sys.stderr)
            return 2
        model = baseline_model(config, sigma)
    if args.corpus is not None:
        return _evaluate_corpus(model, args, fitted)
    batch = args.batch_size or EVAL_BATCH_SIZE
    result = full_evaluation(model, Path(args.data), args.split, batch, args.timing_scenes)
    if fitted is not None:
        result["baseline_noise"] = {"sigma": list(model.config.baseline_noise), **fitted}
    rows = {f"{result['id']} (all)": result["metrics"], f"{result['id']} (targets)": result["metrics_target"]}
    if model.calibration.fitted:
        rows[f"{result['id']} (all, raw)"] = result["metrics_uncalibrated"]
    print(format_metrics(rows))
    print(format_uncertainty(result).replace("→", "->"))
    timing = result["inference"]
    if timing is not None:
        lo, hi = timing["ci95_ms"]
        print(
            f"inference per forecast objective (batch 1, 1 thread, {timing['scenes']} scenes): "
            f"{timing['mean_ms']:.2f} ms (95% CI {lo:.2f}-{hi:.2f}), {timing['per_agent_ms']:.3f} ms/agent"
        )
    if args.json is not None:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


def _evaluate_corpus(model: MTPGO, args: argparse.Namespace, fitted: dict[str, Any] | None) -> int:
    """``mtpgo evaluate --corpus``: the test split of every built corpus test set."""
    from mtpgo.training.evaluate import format_metrics
    from mtpgo.training.generalisation import TEST_SETS, evaluate_test_sets

    try:
        sets = evaluate_test_sets(model, args.corpus, heldout=True, batch_size=args.batch_size)
    except ValueError as exc:
        print(f"mtpgo evaluate: error: {exc}", file=sys.stderr)
        return 2
    mid = model.config.model_id
    rows = {f"{mid} {name} ({who})": block[key] for name, block in sets.items()
            for who, key in (("all", "metrics"), ("targets", "metrics_target"))}  # fmt: skip
    print(format_metrics(rows))
    for name in sets:
        print(f"{name}: {TEST_SETS[name]}, {sets[name]['scenes']} scenes")
    result: dict[str, Any] = {"id": mid, "corpus": str(args.corpus), "test_sets": sets}
    if fitted is not None:
        result["baseline_noise"] = {"sigma": list(model.config.baseline_noise), **fitted}
    if args.json is not None:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from mtpgo.training.reproduce import ReproduceOptions, reproduce

    if args.score_corpus:
        from mtpgo.training.generalisation import score_store

        if args.corpus is None:
            print("mtpgo reproduce --score-corpus needs --corpus DIR", file=sys.stderr)
            return 2
        scored = score_store(Path(args.store), Path(args.corpus), tuple(args.entry or ()))
        print(f"scored {len(scored)} entries: {', '.join(scored) or 'none'}")
        return 0
    options = ReproduceOptions(
        budget_minutes=args.budget,
        only=args.only,
        resume=args.resume,
        store=Path(args.store),
        data_root=Path(args.data_root),
        runs=Path(args.runs),
        jobs=args.jobs,
        batch_size=args.batch_size,
        lr=args.lr,
        report_only=args.report_only,
        entries=tuple(args.entry or ()),
        docs=Path(args.docs),
        input_offset=args.input_offset,
        epochs=args.epochs,
        corpus=None if args.corpus is None else Path(args.corpus),
        train_corpus=args.train_corpus,
        init_from_store=args.init_from_store,
        init_lr=args.init_lr,
        mode_weight=args.mode_weight,
        retrain=args.retrain,
        calibration_scenes=args.calibration_scenes or None,
    )
    return reproduce(options)


def _add_train(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from mtpgo.models.config import ModelConfig
    from mtpgo.training.args import add_fields
    from mtpgo.training.config import TrainConfig
    from mtpgo.training.standard import cache_dir

    p = sub.add_parser("train", help="train one model (the paper's procedure; resumable; torchrun-ready)")
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help="a TrainConfig JSON file (TrainConfig.to_dict); the flags given override its fields",
    )
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    choices = {
        "dataset": DATASETS,
        "motion": list(LEARNED_MOTION_MODELS),
        "solver": SOLVERS,
    }
    model_helps = {
        "dataset": "training data set (required without --config)",
        "motion": "learned motion model (required without --config)",
        "scale_inputs": "network outputs in units of the input bounds (default on)",
        "input_offset": "inputs relative to those the t0 state implies (default on)",
    }
    group = p.add_argument_group("model (ModelConfig)")
    add_fields(group, ModelConfig, _MODEL_FLAGS, choices, model_helps)
    helps = {
        "data": f"scene-cache root written by mtpgo data prepare --out (default {cache_dir()})",
        "out": "run folder (default runs/<dataset>/<motion>-<solver>)",
        "val_scenes": "validate on the first VAL_SCENES validation scenes (0: all; default 1024)",
    }
    add_fields(p.add_argument_group("training (TrainConfig)"), TrainConfig, _train_flags(), helps=helps)
    p.add_argument(
        "--calibrate",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="fit the post-hoc calibration of OUT/best.pt on the val split after training",
    )
    p.set_defaults(func=_train)


def _add_evaluate(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from mtpgo.training.standard import cache_dir

    p = sub.add_parser("evaluate", help="test metrics and inference time of a checkpoint or a baseline")
    p.add_argument("checkpoint", nargs="?", type=Path, default=None, help="checkpoint file (.pt)")
    p.add_argument(
        "--baseline", choices=list(BASELINE_MOTION_MODELS), default=None, help="evaluate a baseline instead"
    )
    p.add_argument("--dataset", choices=DATASETS, default=None, help="data set of --baseline")
    p.add_argument("--solver", choices=SOLVERS, default="rk4", help="solver of --baseline")
    p.add_argument("--split", choices=("train", "val", "test"), default="test")
    p.add_argument("--data", type=Path, default=cache_dir(), help="scene-cache root")
    p.add_argument(
        "--fit-data",
        type=Path,
        default=None,
        help="scene-cache root whose train split fits --baseline's process noise (default: --data); "
        "for test-only caches such as the corpus's unseen-site sets",
    )
    p.add_argument(
        "--corpus",
        type=Path,
        default=None,
        help="score the test sets of this corpus (mtpgo data corpus) instead of --data; --baseline "
        "fits its noise on the corpus's train set",
    )
    p.add_argument(
        "--batch-size", type=int, default=None, help="scenes per forward pass (default: EVAL_BATCH_SIZE, 512)"
    )
    p.add_argument("--timing-scenes", type=int, default=100, help="scenes timed at batch 1 (0: skip)")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--json", type=Path, default=None, help="also write the result as JSON here")
    p.set_defaults(func=_evaluate)


def _add_reproduce(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from mtpgo.training.reproduce import ReproduceOptions

    defaults = ReproduceOptions()  # the flags' defaults are the options' own
    p = sub.add_parser(
        "reproduce", help="train/evaluate the paper's grid into the store; write docs/results.md"
    )
    p.add_argument("--budget", type=float, default=defaults.budget_minutes, help="training minutes per model")
    p.add_argument(
        "--epochs",
        type=int,
        default=defaults.epochs,
        help="epochs each training plans at most (the budget may cut it)",
    )
    p.add_argument("--only", choices=("table2", "table3"), default=None)
    p.add_argument("--resume", action="store_true", help="resume partial runs in --runs")
    p.add_argument("--store", default=str(defaults.store))
    p.add_argument("--data-root", default=str(defaults.data_root), help="standard data sets folder")
    p.add_argument("--runs", default=str(defaults.runs), help="run folders (git-ignored)")
    p.add_argument("--jobs", type=int, default=defaults.jobs, help="trainings in parallel (one thread each)")
    p.add_argument(
        "--batch-size", type=int, default=defaults.batch_size, help="scenes per step under the budget"
    )
    p.add_argument("--lr", type=float, default=defaults.lr, help="learning rate under the budget")
    p.add_argument(
        "--calibration-scenes",
        type=int,
        default=defaults.calibration_scenes,
        help="scenes each entry's calibration is fitted on at most (0: all; fewer: a faster, noisier fit)",
    )
    p.add_argument("--report-only", action="store_true", help="only rewrite docs/results.md and plots")
    p.add_argument(
        "--corpus",
        default=None,
        help="also score every entry on this corpus's unseen and out-of-range sites (docs/corpus.md)",
    )
    p.add_argument(
        "--train-corpus",
        action="store_true",
        help="train every entry on the --corpus training sites and test it on the unseen sites",
    )
    p.add_argument(
        "--score-corpus",
        action="store_true",
        help="only score the store's entries (or --entry) on the --corpus test sets into their sidecars",
    )
    p.add_argument(
        "--init-from-store",
        action="store_true",
        help="start each learned entry from its checkpoint in --store (fine-tuning; the sidecar says so)",
    )
    p.add_argument(
        "--init-lr",
        type=float,
        default=defaults.init_lr,
        help="learning rate of the --init-from-store trainings",
    )
    p.add_argument(
        "--mode-weight",
        type=float,
        default=defaults.mode_weight,
        help="weight of the mixture weights' cross-entropy against the best component (0: the paper)",
    )
    p.add_argument(
        "--retrain", action="store_true", help="train the selected entries even when the store has them"
    )
    p.add_argument("--entry", action="append", help="only this model id (repeatable)")
    p.add_argument("--docs", default=str(Path(__file__).resolve().parents[2] / "docs"), help="report folder")
    p.add_argument(
        "--input-offset",
        action=argparse.BooleanOptionalAction,
        default=defaults.input_offset,
        help="train with ModelConfig.input_offset (inputs relative to those the t0 state implies)",
    )
    p.set_defaults(func=_reproduce)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``train``, ``evaluate`` and ``reproduce`` (once, however often it is called)."""
    if "train" in subparsers.choices:
        return
    _add_train(subparsers)
    _add_evaluate(subparsers)
    _add_reproduce(subparsers)
