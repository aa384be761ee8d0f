"""``mtpgo data synth``: generate synthetic highD/rounD recordings with SUMO.

Hooked into ``mtpgo data`` by :func:`register_synth`.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
import typing
from collections.abc import Sequence
from pathlib import Path

from mtpgo.data.synth.generate import synthesize, synthesize_sites
from mtpgo.data.synth.scenarios import SCENARIOS, Scenario, get_scenario
from mtpgo.data.synth.sites import SITE_FAMILIES

__all__ = ["apply_overrides", "register_synth", "run_synth"]

_NOT_SETTABLE = ("kind", "vehicle_types", "on_ramps", "off_ramps", "incident")


def _convert(name: str, current: object, text: str, integer: bool = False) -> object:
    if isinstance(current, tuple):
        return tuple(float(v) for v in text.split(","))
    if isinstance(current, bool):
        if text.lower() not in ("true", "false"):
            raise ValueError(f"{name} takes true or false, got {text!r}")
        return text.lower() == "true"
    if isinstance(current, int):
        return int(text)
    if current is None or isinstance(current, float):
        if text.lower() == "none":
            return None
        return int(text) if integer else float(text)
    return text


def apply_overrides(scn: Scenario, assignments: Sequence[str]) -> Scenario:
    """Return ``scn`` with ``name=value`` assignments applied (tuples as comma-separated numbers).

    Raises:
        ValueError: malformed assignment or unknown/unsettable field; the message lists valid fields.
    """
    fields = {f.name for f in dataclasses.fields(scn)} - set(_NOT_SETTABLE)
    hints = typing.get_type_hints(type(scn))
    changes: dict[str, object] = {}
    for item in assignments:
        name, sep, text = item.partition("=")
        if not sep or name not in fields:
            raise ValueError(
                f"bad --set {item!r}: expected NAME=VALUE with NAME one of {', '.join(sorted(fields))}"
            )
        integer = int in typing.get_args(hints[name])  # an optional integer such as lead_out_lanes
        changes[name] = _convert(name, getattr(scn, name), text, integer)
    return dataclasses.replace(scn, **changes)  # type: ignore[arg-type]


def run_synth(args: argparse.Namespace) -> int:
    """Run ``mtpgo data synth`` with parsed ``args``; print one line per recording.

    Returns:
        0, or 2 after printing the message of a bad parameter (``ValueError``) to stderr.
    """
    t0 = time.perf_counter()
    try:
        one_site = args.scenario is not None and args.sites is None and args.family is None
        if not one_site and (args.scenario is not None or args.sites is None or args.family is None):
            raise ValueError("give --scenario (one site) or --sites N with --family (a site per recording)")
        if args.sites is not None:
            if args.set:
                raise ValueError("--set applies to --scenario; the --family ranges are fixed")
            summaries = synthesize_sites(
                args.family, args.sites, args.minutes, args.seed, Path(args.out), args.workers, args.first_id
            )
        else:
            scn = apply_overrides(get_scenario(args.scenario), args.set or [])
            summaries = synthesize(
                scn, args.minutes, args.seed, Path(args.out), args.recordings, args.workers, args.first_id
            )
    except ValueError as exc:
        print(f"mtpgo data synth: error: {exc}", file=sys.stderr)
        return 2
    for s in summaries:
        print(f"recording {s.recording_id:02d}: seed {s.seed}, {s.num_tracks} tracks, {s.num_frames} frames")
    elapsed = time.perf_counter() - t0
    what = args.scenario or f"{args.family} site"
    print(f"wrote {len(summaries)} {what} recordings to {Path(args.out) / 'data'} in {elapsed:.1f} s")
    return 0


def register_synth(data_sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``synth`` subcommand to the ``mtpgo data`` subparsers ``data_sub``."""
    p = data_sub.add_parser(
        "synth",
        help="generate synthetic highD/rounD recordings with SUMO",
        description="Simulate highway or roundabout traffic with Eclipse SUMO at 25 Hz and write it in the "
        "highD (highway) or rounD (roundabout) file format, background image included, under OUT/data.",
    )
    p.add_argument("--scenario", choices=sorted(SCENARIOS), help="which site to simulate")
    p.add_argument(
        "--sites",
        type=int,
        default=None,
        help="draw a new site per recording from --family's ranges (N sites = N recordings)",
    )
    p.add_argument(
        "--family",
        choices=list(SITE_FAMILIES),
        default=None,
        help="site ranges of --sites (docs/corpus.md); the -out families lie outside the training ranges",
    )
    p.add_argument("--minutes", type=float, required=True, help="total recorded minutes over all recordings")
    p.add_argument("--seed", type=int, default=0, help="master seed (same seed: identical files)")
    p.add_argument("--out", required=True, help="output directory (files go to OUT/data)")
    p.add_argument("--recordings", type=int, default=4, help="number of recordings of --scenario")
    p.add_argument(
        "--workers", type=int, default=None, help="parallel processes (default: min(recordings, CPUs))"
    )
    p.add_argument(
        "--first-id", type=int, default=None, help="first recording id (default: highD 1, rounD 0)"
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="override a scenario parameter, e.g. --set length=500 --set flow=1200,1800 (repeatable)",
    )
    p.set_defaults(func=run_synth)
