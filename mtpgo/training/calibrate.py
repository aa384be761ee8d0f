"""``mtpgo calibrate``: fit the post-hoc calibration of a trained model on its validation split.

:func:`fit_model_calibration` runs the model once over the split, fits
:func:`mtpgo.models.calibration.fit_calibration` on the raw predictions and records the coverage
(:mod:`mtpgo.models.uncertainty`) before and after on that split. :func:`calibrate_checkpoint` writes
the result into a checkpoint file (what ``mtpgo train`` does after training);
:func:`calibrate_store_entry` does it for a store entry through the store's own writer
(:func:`mtpgo.training.store.write_entry`), re-evaluating the test split so that the sidecar's
metrics, uncertainty and calibration blocks, and its sha256, stay consistent.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from pathlib import Path
from typing import Any, Final

import torch
from torch.utils.data import Dataset, Subset
from torch_geometric.data import Data

from mtpgo.data.dataset import make_loader, spread
from mtpgo.models.build import load_checkpoint, save_checkpoint
from mtpgo.models.calibration import Calibration, apply_calibration, fit_calibration
from mtpgo.models.predictor import MTPGO
from mtpgo.models.uncertainty import UncertaintyAccumulator, coverage_fraction, coverage_summary
from mtpgo.training.evaluate import EVAL_BATCH_SIZE

__all__ = ["calibrate_checkpoint", "calibrate_store_entry", "fit_model_calibration", "register"]

log = logging.getLogger(__name__)

_WRITER_KEYS: Final[tuple[str, ...]] = ("sha256",)  # filled in by write_entry itself
CALIBRATION_SCENES: Final[int] = 4096  # validation scenes a calibration is fitted on at most


@torch.no_grad()
def fit_model_calibration(
    model: MTPGO,
    dataset: Dataset[Data],
    split: str = "val",
    batch_size: int = EVAL_BATCH_SIZE,
    max_scenes: int | None = CALIBRATION_SCENES,
) -> Calibration:
    """Fit ``model``'s calibration on the scenes of ``dataset`` (all agents); the model is not changed.

    At most ``max_scenes`` scenes, spread evenly over the split (its recordings, so its sites), are
    used (``None``: all); :func:`~mtpgo.models.calibration.fit_calibration` then fits on at most
    :data:`~mtpgo.models.calibration.MAX_FIT_AGENTS` of their agents.

    Returns:
        The calibration, with ``fitted_on`` (split, scenes, agents, ANLL before/after) and ``coverage``
        (pooled coverages before and after on this split).
    """
    model.eval()
    total = len(dataset)  # type: ignore[arg-type]
    if max_scenes is not None and total > max_scenes:
        dataset = Subset(dataset, spread(total, max_scenes))
    batches, sites = [], []
    for batch in make_loader(dataset, batch_size=batch_size, shuffle=False):
        pred = model(batch)  # the raw mixture: calibration is fitted on it
        batches.append((pred.pi, pred.mean, pred.cov, batch.y[..., :2], batch.fut_mask))
        sites.append(batch.recording_id[batch.batch])  # a recording is one site
    scenes = len(dataset)  # type: ignore[arg-type]
    with torch.enable_grad():
        facts = {"split": split, "scenes": scenes, "split_scenes": total}
        fitted = fit_calibration(batches, facts, sites=sites)
    share = coverage_fraction(scenes)
    before, after = (
        UncertaintyAccumulator(coverage_fraction=share),
        UncertaintyAccumulator(coverage_fraction=share),
    )
    for pi, mean, cov, y, mask in batches:
        before.update(pi, mean, cov, y, mask)
        cal_pi, cal_cov = apply_calibration(fitted, pi, cov)  # what MTPGO.predict applies
        after.update(cal_pi, mean, cal_cov, y, mask)
    was, now = coverage_summary(before.compute()), coverage_summary(after.compute())
    coverage: dict[str, Any] = {"split": split, "before": was, "after": now}
    log.info(
        "%s: calibration T=%.3g, scale %.3g..%.3g; %s HPD50 %.3f -> %.3f, HPD95 %.3f -> %.3f, "
        "ANLL %.3f -> %.3f",
        model.config.model_id, fitted.temperature, min(fitted.cov_scale), max(fitted.cov_scale), split,
        was["hpd50"], now["hpd50"], was["hpd95"], now["hpd95"],
        fitted.fitted_on["anll_before"], fitted.fitted_on["anll_after"],
    )  # fmt: skip
    return dataclasses.replace(fitted, coverage=coverage)


def calibrate_checkpoint(path: Path, cache: Path, split: str = "val", out: Path | None = None) -> Calibration:
    """Fit the calibration of the checkpoint ``path`` on ``split`` of the scene cache ``cache``.

    The checkpoint is saved (its weights and meta unchanged) to ``out`` (default: in place).
    """
    from mtpgo.data.cache import load_split

    model, meta = load_checkpoint(path)
    model.calibration = fit_model_calibration(
        model, load_split(cache, model.config.dataset, split, model.config.reads_context), split
    )
    save_checkpoint(out or path, model, meta)
    return model.calibration


def calibrate_store_entry(
    store: Path, model_id: str, cache: Path, split: str = "val", corpus: Path | None = None
) -> dict[str, Any]:
    """Fit the calibration of a store entry on ``split`` and rewrite the entry.

    The entry is re-evaluated on the test split (inference timing kept from the sidecar) and rewritten
    with :func:`~mtpgo.training.store.write_entry`. An entry trained on the corpus is fitted on the
    corpus's calibration sites (:func:`mtpgo.data.corpus.calibration_split`; ``split`` is not used)
    and tested on its unseen sites, as ``mtpgo reproduce --train-corpus`` does; an entry with corpus
    test sets (``test_sets``) has them scored again, since its calibrated ANLL there changes too. Both
    need ``corpus``.

    Returns:
        The new sidecar.

    Raises:
        ValueError: no such entry in ``store``, or an entry that needs ``corpus`` without it.
    """
    from mtpgo.data.cache import load_split
    from mtpgo.data.corpus import calibration_split, corpus_cache
    from mtpgo.training.evaluate import full_evaluation
    from mtpgo.training.generalisation import evaluate_test_sets
    from mtpgo.training.store import entry_paths, read_entry, trained_on_corpus, write_entry

    sidecar = read_entry(store, model_id)
    if sidecar is None:
        raise ValueError(f"no store entry {model_id!r} in {store}")
    on_corpus = trained_on_corpus(sidecar)
    if (on_corpus or sidecar.get("test_sets")) and corpus is None:
        why = "was trained on the corpus" if on_corpus else "has corpus test sets"
        raise ValueError(f"store entry {model_id!r} {why}: give the corpus folder (--corpus)")
    fit_cache, fit_split, label, test_cache = cache, split, split, cache
    if on_corpus and corpus is not None:
        fit_cache, fit_split, label = calibration_split(corpus, sidecar["dataset"])
        test_cache = corpus_cache(corpus, "unseen")
    pt, _ = entry_paths(store, model_id)
    model, _ = load_checkpoint(pt)
    scenes = load_split(fit_cache, model.config.dataset, fit_split, model.config.reads_context)
    model.calibration = fit_model_calibration(model, scenes, label)
    result = full_evaluation(model, test_cache, "test", timing_scenes=0)
    result.pop("inference")
    if sidecar.get("test_sets") and corpus is not None:
        known = {}
        if on_corpus:  # its own test split is the unseen set: scored just now
            unseen = {k: result[k] for k in ("metrics", "metrics_target")}
            known["unseen"] = unseen | {"scenes": result["evaluation"]["scenes"]}
        result["test_sets"] = evaluate_test_sets(model, corpus, heldout=on_corpus, known=known)
    meta = {k: v for k, v in sidecar.items() if k not in _WRITER_KEYS} | result
    write_entry(store, model, meta)
    entry = read_entry(store, model_id)
    assert entry is not None
    return entry


def _calibrate(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    if (args.checkpoint is None) == (not args.entry):
        print("mtpgo calibrate: give a CHECKPOINT or --entry ID (with --store)", file=sys.stderr)
        return 2
    if args.checkpoint is not None:
        cal = calibrate_checkpoint(args.checkpoint, args.data, args.split, args.out)
        print(json.dumps(cal.to_dict(), indent=1))
        return 0
    for model_id in args.entry:
        entry = calibrate_store_entry(Path(args.store), model_id, args.data, args.split, args.corpus)
        summary = {"id": model_id, "calibration": entry["calibration"]}
        print(json.dumps(summary, indent=1))
    return 0


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``mtpgo calibrate``."""
    from mtpgo.training.standard import cache_dir
    from mtpgo.training.store import DEFAULT_STORE

    p = subparsers.add_parser(
        "calibrate", help="fit the post-hoc calibration of a checkpoint or store entry on its val split"
    )
    p.add_argument("checkpoint", nargs="?", type=Path, default=None, help="checkpoint file (.pt)")
    p.add_argument("--out", type=Path, default=None, help="write the checkpoint here (default: in place)")
    p.add_argument("--entry", action="append", help="store entry id instead (repeatable)")
    p.add_argument("--store", default=str(DEFAULT_STORE), help="model store of --entry")
    p.add_argument("--split", choices=("train", "val", "test"), default="val", help="split fitted on")
    p.add_argument("--data", type=Path, default=cache_dir(), help="scene-cache root")
    p.add_argument(
        "--corpus", type=Path, default=None,
        help="corpus folder (`mtpgo data corpus`): needed for an --entry trained on it or scored on it",
    )  # fmt: skip
    p.add_argument("--threads", type=int, default=1)
    p.set_defaults(func=_calibrate)
