"""``docs/results.md``: the paper's Tables II and III beside ours, generated from the model store.

Every number in the file comes from the store's metadata (``models/store/*/*.json``; the model config
from the checkpoint for sidecars written before they held it), the standard data sets'
``standard.json`` and :mod:`mtpgo.training.paper`, and the rounD error by phase is computed from the
store's checkpoints on the standard test split (:mod:`mtpgo.training.phases`); nothing is typed by hand.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import torch

from mtpgo.models.build import with_legacy_defaults
from mtpgo.models.metrics import METRICS
from mtpgo.models.motion import LEARNED_MOTION_MODELS, build_motion_model
from mtpgo.scene import DATASETS, dataset_spec
from mtpgo.training.calibration_report import calibration_figures, calibration_section
from mtpgo.training.generalisation import counted, generalisation_section
from mtpgo.training.manoeuvres import manoeuvre_section
from mtpgo.training.paper import (
    BASELINES,
    PAPER_TABLE2,
    PAPER_TABLE3,
    TABLE3_MOTIONS,
    TABLE3_SOLVERS,
    Row,
    grid,
)
from mtpgo.training.phases import phase_section
from mtpgo.training.standard import STANDARD, standard_facts
from mtpgo.training.store import read_entries, store_size, trained_on_corpus

__all__ = ["check_targets", "results_markdown", "tested_on_unseen", "write_report"]

# the baselines the targets name (CTRV and CTRA are in the tables, not in these targets)
_TARGET_BASELINES = ("cv", "ca")


def _name(dataset: str) -> str:
    return f"{dataset_spec(dataset).title} (synthetic)"


def _cell(ours: float | None, paper: float | None) -> str:
    mine = "—" if ours is None or not math.isfinite(ours) else f"{ours:.2f}"
    return f"{mine} ({'—' if paper is None else f'{paper:.2f}'})"


def tested_on_unseen(entry: dict[str, Any]) -> bool:
    """Whether the entry's test split is sites its training never saw (trained on the corpus)."""
    return ((entry.get("training") or {}).get("data") or {}).get("test_set") == "unseen"


_UNSEEN_MARK = "†"
_UNSEEN_NOTE = (
    f"{_UNSEEN_MARK} trained on the corpus's training sites and tested on its unseen sites "
    "(docs/corpus.md); the other rows are trained on the standard data set's one site and tested on "
    "held-out recordings of it, so the two kinds of row do not compare."
)


def _row(label: str, entry: dict[str, Any] | None, paper: Row | None) -> str:
    if entry is not None and tested_on_unseen(entry):
        label += f" {_UNSEEN_MARK}"
    if entry is None:
        cells = [
            f"not trained ({'—' if paper is None or paper[i] is None else f'{paper[i]:.2f}'})"
            for i in range(6)
        ]
    else:
        m = entry.get("metrics_uncalibrated") or entry["metrics"]  # the raw mixture, as the paper's
        cells = [_cell(m.get(k), None if paper is None else paper[i]) for i, k in enumerate(METRICS)]
    return f"| {label} | " + " | ".join(cells) + " |"


def _header(first: str) -> list[str]:
    return [f"| {first} | " + " | ".join(k.upper() for k in METRICS) + " |", "|---" * 7 + "|"]


def check_targets(entries: dict[str, dict[str, Any]]) -> list[str]:
    """The issue's targets per data set, as Markdown bullet lines (pass/fail with the numbers).

    1. every learned model beats both CV and CA on ADE, FDE and MR;
    2. the best learned model's ADE is at most a third of CV's.

    Learned models are compared with the baselines tested on the same kind of test split (unseen
    sites, or held-out recordings of the training site): the learned models whose split differs from
    the baselines' are left out and counted.
    """
    lines = []
    for ds in DATASETS:
        base = {b: entries.get(f"{ds}/{b}-rk4") for b in _TARGET_BASELINES}
        known = [v for v in base.values() if v is not None]
        unseen = bool(known) and all(tested_on_unseen(v) for v in known)
        learned = {k: v for k, v in entries.items() if v["dataset"] == ds and v["motion"] not in BASELINES}
        other = sorted(k for k, v in learned.items() if tested_on_unseen(v) != unseen)
        learned = {k: v for k, v in learned.items() if k not in other}
        if any(v is None for v in base.values()) or not learned:
            lines.append(f"- {_name(ds)}: not checkable yet (baselines or learned models missing)")
            continue
        where = "unseen sites" if unseen else "held-out recordings of the training site"
        left = (
            f"; {counted(len(other), 'entry', 'entries')} tested on the other kind of split left out"
            if other
            else ""
        )
        bad = []
        for mid, e in sorted(learned.items()):
            for k in ("ade", "fde", "mr"):
                worst = min(b["metrics"][k] for b in base.values() if b is not None)
                if not e["metrics"][k] < worst:
                    bad.append(f"{mid} {k.upper()} {e['metrics'][k]:.3f} ≥ {worst:.3f}")
        verdict = "met" if not bad else "NOT met: " + "; ".join(bad)
        models = counted(len(learned), "learned model")
        lines.append(
            f"- {_name(ds)}: all {models} in the store beat CV and CA on ADE, FDE, MR "
            f"(tested on {where}{left}): {verdict}"
        )
        best_id, best = min(learned.items(), key=lambda kv: kv[1]["metrics"]["ade"])
        cv = base["cv"]["metrics"]["ade"] if base["cv"] is not None else math.nan
        ade = best["metrics"]["ade"]
        verdict = "met" if ade <= cv / 3.0 else "NOT met"
        lines.append(
            f"- {_name(ds)}: best learned ADE {ade:.3f} ({best_id}) vs CV {cv:.3f} "
            f"(ratio {ade / cv:.3f}, target ≤ 0.333): {verdict}"
        )
    return lines


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    """Markdown table lines."""
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return out + ["| " + " | ".join(r) + " |" for r in rows]


def _data_section(root: Path) -> list[str]:
    facts = standard_facts(root)
    rows = []
    for ds, spec in STANDARD.items():
        f = facts.get(ds, {})
        s = f.get("samples") or {}
        sizes = " / ".join(str(s.get(k, "?")) for k in ("train", "val", "test"))
        cells = [ds, spec.scenario, f"{spec.minutes:g}", str(spec.recordings), str(spec.seed), sizes]
        rows.append([*cells, str(f.get("generate_s", "?"))])
    header = [
        "data set",
        "scenario",
        "minutes",
        "recordings",
        "seed",
        "train / val / test scenes",
        "generation [s]",
    ]
    return [
        "## Data",
        "",
        "The project's standard SUMO data sets (`mtpgo.training.standard`), generated by",
        "`mtpgo data synth` and prepared by `mtpgo data prepare` (split by recording 70/15/15,",
        "one prediction per second per target):",
        "",
        *_table(header, rows),
        "",
    ]


def _corpus_section(entries: dict[str, dict[str, Any]]) -> list[str]:
    """The corpus the corpus-trained entries were trained and tested on, from their sidecars."""
    rows = []
    for ds in sorted({e["dataset"] for e in entries.values()}):
        corpus = [e for e in entries.values() if e["dataset"] == ds and trained_on_corpus(e)]
        if not corpus:
            continue
        facts = corpus[0]["training"]["data"]
        for part in ("train", "test"):
            p = facts.get(part) or {}
            s = p.get("samples") or {}
            sites = sum(len(v) for v in (p.get("recordings") or {}).values())
            sizes = " / ".join(str(s.get(k, "?")) for k in ("train", "val", "test"))
            name = "training sites (split by site)" if part == "train" else "unseen sites (the test split)"
            seconds = f"{p.get('generate_s', '?')} / {p.get('prepare_s', '?')}"
            rows.append(
                [ds, name, str(sites), str(p.get("minutes", "?")), str(p.get("tracks", "?")), sizes, seconds]
            )
    if not rows:
        return []
    header = [
        "data set",
        "part",
        "sites",
        "minutes",
        "tracks",
        "train / val / test scenes",
        "generate / prepare [s]",
    ]
    note = (
        "Entries marked † were trained on the site-diverse corpus (`mtpgo data corpus`, docs/corpus.md: "
        "one drawn site per recording, split by site) and tested on its unseen sites; the whole corpus "
        "(both road types, also held-out and out-of-range sites) builds in about 12.5 min on two idle cores."
    )
    return ["## Corpus", "", note, "", *_table(header, rows), ""]


def _offset(entry: dict[str, Any], store: Path) -> str:
    """``ModelConfig.input_offset`` of an entry whose motion model it changes: "on"/"off", else "—".

    From the sidecar's ``model_config``, or the checkpoint's config for sidecars written before it.
    """
    motion = build_motion_model(entry["motion"])
    changed = motion.input_offset(torch.zeros(1, 7)) is not None
    if not changed and getattr(motion, "relative_kinematics", None) is None:
        return "—"
    config = entry.get("model_config")
    if config is None:
        pt = store / entry["checkpoint"]
        config = torch.load(pt, map_location="cpu", weights_only=True)["config"] if pt.is_file() else None
    if config is None:
        return "?"
    return "on" if with_legacy_defaults(config)["input_offset"] else "off"


def _started_from(training: dict[str, Any]) -> str:
    """What a fine-tuned entry's starting checkpoint had been trained on (``—``: fresh weights)."""
    init = training.get("init")
    if not init:
        return "—"
    where = "corpus" if (init.get("data") or {}).get("source") == "corpus" else "standard site"
    cell = f"{(init.get('seconds') or 0.0) / 60.0:.0f} min, {init.get('steps', '?')} steps ({where})"
    return cell + ", itself fine-tuned" if init.get("init") else cell


def _training_section(entries: dict[str, dict[str, Any]], store: Path) -> list[str]:
    rows = []
    for mid in sorted(entries):
        e = entries[mid]
        t = e.get("training", {})
        rc = t.get("recipe", {})
        inf = e.get("inference") or {}
        bounds = ", ".join(f"{k} {v:.3g}" for k, v in (e.get("input_bounds") or {}).items()) or "—"
        ms = f"{inf['mean_ms']:.1f} ± {inf['mean_ms'] - inf['ci95_ms'][0]:.1f}" if inf else "—"
        cells = [mid, t.get("epochs", "—"), t.get("steps", "—"), rc.get("batch_size", "—"), rc.get("lr", "—")]
        cells += [f"{(t.get('seconds') or 0.0) / 60.0:.1f}", t.get("best_epoch", "—"), e.get("parameters", 0)]
        rows.append([str(c) for c in [*cells, _started_from(t), bounds, _offset(e, store), ms]])
    header = ["model", "epochs", "steps", "batch", "lr", "train [min]", "best epoch", "parameters"]
    header += ["fine-tuned from", "input bounds", "input offset", "inference [ms, 95% CI]"]
    note = (
        "Input offset: the inputs (1XI, 2XI, CL, CT, UC, ST) or fields (NODE1, NODE2) are predicted "
        "relative to the ones the t0 velocity / acceleration imply (`ModelConfig.input_offset`, a "
        "deviation from the paper, on for models trained since it exists); off: the paper's "
        "parametrisation. Fine-tuned from: the training started from the entry's earlier checkpoint "
        "(`mtpgo reproduce --init-from-store`), trained as that cell says; train [min] is the "
        "fine-tuning alone."
    )
    return ["## Training runs", "", *_table(header, rows), "", note, ""]


def results_markdown(store: Path, root: Path, figures: list[str], corpus: Path | None = None) -> str:
    """The whole ``results.md`` text; ``corpus`` is where the highD error breakdown's test sites are."""
    entries = read_entries(store)
    wanted = [e.id for e in grid()]
    missing = [m for m in wanted if m not in entries]
    budgets = sorted(
        {e.get("training", {}).get("recipe", {}).get("budget_minutes") for e in entries.values()} - {None}
    )
    used = ", ".join(f"{b:g} min" for b in budgets) or "—"
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    lines = [
        "# Results: the paper's tables on the project's synthetic data",
        "",
        f"Generated by `mtpgo reproduce` from the model store (`{Path(store).name}/`, {len(entries)} of "
        f"{len(wanted)} grid entries, {store_size(store) / 1e6:.1f} MB) on {stamp}. "
        "Do not edit: rerun `mtpgo reproduce --report-only`.",
        "",
        "Each cell is **ours (paper)**. The paper trained on the real highD/rounD recordings for 100 "
        "epochs on a GPU; ours are trained on small SUMO data sets under a wall-clock budget per model on "
        f"a shared 2-core CPU (budgets used: {used}), with batch size and learning rate adapted to the "
        "budget (see the training table). Absolute numbers are therefore not comparable with the "
        "paper's; the orderings are what can be compared. Metrics are averaged over all agents of all "
        "test scenes (FDE, MR, FNLL over the agents observed at 5 s).",
        "",
    ]
    lines += _data_section(root)
    lines += _corpus_section(entries)
    lines += ["## Targets", "", *check_targets(entries), ""]
    lines += generalisation_section(entries)
    for ds in DATASETS:
        lines += [f"## Table II — {_name(ds)}, RK4", "", *_header("model")]
        for m in (*BASELINES[::-1], *LEARNED_MOTION_MODELS):
            lines.append(_row(m.upper(), entries.get(f"{ds}/{m}-rk4"), PAPER_TABLE2.get((ds, m))))
        lines.append("")
        if any(tested_on_unseen(e) for e in entries.values() if e["dataset"] == ds):
            lines += [_UNSEEN_NOTE, ""]
    lines += ["## Table III — rounD (synthetic), solvers", "", *_header("model / solver")]
    for m in TABLE3_MOTIONS:
        for s in TABLE3_SOLVERS:
            lines.append(_row(f"{m.upper()} {s}", entries.get(f"round/{m}-{s}"), PAPER_TABLE3.get((m, s))))
    lines.append("")
    if any(tested_on_unseen(e) for e in entries.values() if e["dataset"] == "round"):
        lines += [_UNSEEN_NOTE, ""]
    lines += phase_section(entries, Path(store), Path(root))
    lines += manoeuvre_section(entries, Path(store), corpus)
    lines += _training_section(entries, Path(store))
    lines += calibration_section(entries)
    lines += ["## Figures", ""] + [f"![{f}](img/{f})" for f in figures] + [""]
    lines += ["## Missing", ""]
    lines += [f"- {', '.join(missing)}" if missing else "- nothing: the whole grid is in the store", ""]
    return "\n".join(lines)


def write_report(store: Path, docs: Path, root: Path, corpus: Path | None = None) -> Path:
    """Write ``docs/results.md`` and the figures under ``docs/img/`` (see :mod:`mtpgo.training.plots`)."""
    from mtpgo.training.plots import write_figures

    img = Path(docs) / "img"
    img.mkdir(parents=True, exist_ok=True)
    entries = read_entries(store)
    figures = write_figures(entries, store, root, img) + calibration_figures(entries, img)
    path = Path(docs) / "results.md"
    path.write_text(results_markdown(store, root, figures, corpus))
    return path
