"""``mtpgo data ...``: ``prepare`` (recordings -> scene cache) and ``report`` (physical sanity statistics).

``mtpgo data synth`` (the SUMO generator) is registered by :func:`mtpgo.data.synth.cli.register_synth`.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from mtpgo.scene import DATASETS, ROAD_CONTEXTS

__all__ = ["add_data_commands", "register"]

log = logging.getLogger(__name__)


def _centre(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--centre must be X,Y in metres, got {text!r}") from None
    return x, y


def _fractions(text: str) -> tuple[float, float, float]:
    try:
        train, val, test = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--split must be TRAIN,VAL,TEST fractions, got {text!r}") from None
    return train, val, test


def _prepare(args: argparse.Namespace) -> int:
    from mtpgo.data.cache import prepare
    from mtpgo.data.preprocess import PreprocessConfig

    config = PreprocessConfig(
        dataset=args.dataset,
        stride=args.stride,
        seed=args.seed,
        split=args.split,
        min_target_future=args.min_target_future,
        context=args.context,
    )
    manifest = prepare(args.raw, args.out, config, centre=args.centre, workers=args.workers, force=args.force)
    summary = {k: manifest[k] for k in ("dataset", "key", "cached", "samples", "recordings")}
    print(json.dumps(summary, indent=2))
    return 0


def _report(args: argparse.Namespace) -> int:
    from mtpgo.data.readers import read_recordings
    from mtpgo.data.report import format_stats, recording_stats

    for recording in read_recordings(args.raw, args.dataset, centre=args.centre):
        stats = recording_stats(recording, frame_step=args.frame_step)
        print(json.dumps(stats.as_dict()) if args.json else format_stats(stats))
    return 0


def _corpus(args: argparse.Namespace) -> int:
    from mtpgo.data.corpus import DEFAULT_CORPUS_ROOT, build_corpus

    try:
        facts = build_corpus(
            args.out or DEFAULT_CORPUS_ROOT, tuple(args.dataset), args.fraction, args.workers
        )
    except ValueError as exc:
        print(f"mtpgo data corpus: error: {exc}", file=sys.stderr)
        return 2
    print(f"{'set':<10}{'dataset':<8}{'sites':>6}{'minutes':>9}{'tracks':>8}{'scenes':>18}{'gen [s]':>9}")
    for dataset in args.dataset:
        for name, e in facts[dataset].items():
            s = e.get("samples") or {}
            scenes = "/".join(str(s.get(k, 0)) for k in ("train", "val", "test"))
            sites = sum(len(v) for v in (e.get("recordings") or {}).values())
            row = f"{name:<10}{dataset:<8}{sites:>6}{e['minutes']:>9.1f}{e['tracks']:>8}{scenes:>18}"
            print(row + f"{e.get('generate_s', 0.0):>9.1f}")
    return 0


def add_data_commands(data_sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``prepare``, ``report`` and ``corpus`` to the ``mtpgo data`` sub-parsers."""
    prep = data_sub.add_parser("prepare", help="preprocess highD/rounD recordings into the scene cache")
    prep.add_argument("--dataset", required=True, choices=DATASETS)
    prep.add_argument("--raw", required=True, type=Path, help="folder of NN_tracks.csv ... (or its data/)")
    prep.add_argument("--out", required=True, type=Path, help="cache folder (one sub-folder per dataset)")
    prep.add_argument("--centre", type=_centre, help="roundabout centre X,Y [m] in the tracks' frame")
    prep.add_argument(
        "--context",
        choices=sorted(ROAD_CONTEXTS),
        help="road context of the features (default: the data set's paper context; see docs/data.md)",
    )
    prep.add_argument("--stride", type=int, default=5, help="prediction every K down-sampled frames")
    prep.add_argument("--seed", type=int, default=0, help="seed of the recording-level split")
    prep.add_argument("--split", type=_fractions, default=(0.7, 0.15, 0.15), help="TRAIN,VAL,TEST")
    prep.add_argument("--min-target-future", type=int, default=25, help="future steps a target needs")
    prep.add_argument("--workers", type=int, default=None, help="processes (default: CPUs, <= recordings)")
    prep.add_argument("--force", action="store_true", help="rebuild even if the cache key matches")
    prep.set_defaults(func=_prepare)

    rep = data_sub.add_parser("report", help="physical sanity statistics of recordings")
    rep.add_argument("--dataset", required=True, choices=DATASETS)
    rep.add_argument("--raw", required=True, type=Path)
    rep.add_argument("--centre", type=_centre, help="roundabout centre X,Y [m] (else from the data)")
    rep.add_argument("--frame-step", type=int, default=1, help="check gaps/overlaps every K frames")
    rep.add_argument("--json", action="store_true", help="one JSON object per recording")
    rep.set_defaults(func=_report)

    cor = data_sub.add_parser(
        "corpus",
        help="generate and prepare the site-diverse corpus and its leave-site-out test sets (cached)",
        description="SUMO recordings on drawn sites (docs/corpus.md): train (split by site), heldout "
        "(other traffic on the training sites), unseen (new sites, training ranges), ood (sites "
        "outside the ranges) and calib (new sites the calibration is fitted on) per road type, each "
        "prepared into OUT/cache/<set>.",
    )
    cor.add_argument("--out", type=Path, default=None, help="corpus folder (default data_cache/corpus)")
    cor.add_argument("--dataset", nargs="+", choices=DATASETS, default=list(DATASETS))
    cor.add_argument(
        "--fraction", type=float, default=1.0, help="share of every part's sites (>= 2 each), e.g. to time it"
    )
    cor.add_argument("--workers", type=int, default=1, help="processes for SUMO and prepare")
    cor.set_defaults(func=_corpus)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``mtpgo data`` with its subcommands to the top-level ``subparsers``."""
    data = subparsers.add_parser("data", help="read, generate, check and preprocess recordings")
    data_sub = data.add_subparsers(dest="data_command", required=True)
    add_data_commands(data_sub)

    # --- `mtpgo data synth`: owned by the SUMO generator (mtpgo/data/synth/cli.py). ---
    from mtpgo.data.synth.cli import register_synth

    register_synth(data_sub)
