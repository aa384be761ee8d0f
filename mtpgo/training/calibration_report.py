"""The report's calibration section and figures.

From the store's ``uncertainty`` and ``calibration`` sidecar blocks
(:func:`mtpgo.training.evaluate.full_evaluation`).

- A table per data set: test coverage of the 50/90/95 % HPD regions and of the top component's 95 %
  ellipse, ANLL, minADE_6/minFDE_6, Brier-minFDE and the mode ECE, of the raw mixture and the
  calibrated one (``raw → calibrated``), for every entry that has them.
- ``calibration_<dataset>.png``: coverage against nominal level, one line per horizon second, for the
  data set's learned entry of lowest test ADE (solid: calibrated, dashed: raw).
- :func:`calibration_targets`: the calibration issue's targets, checked per horizon second on the
  learned RK4 entries trained on the corpus (their test split is the corpus's unseen sites).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any, Final

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from mtpgo.scene import DATASETS, dataset_spec
from mtpgo.training.store import trained_on_corpus

__all__ = [
    "HPD_TARGETS",
    "calibration_figures",
    "calibration_section",
    "calibration_targets",
    "format_uncertainty",
]

log = logging.getLogger(__name__)
_STEPS_PER_SECOND: Final[int] = 5  # 0.2 s steps
# (column, uncertainty key or "anll", format)
_COLUMNS: Final[tuple[tuple[str, str, str], ...]] = (
    ("HPD 50 %", "hpd50", "{:.2f}"),
    ("HPD 90 %", "hpd90", "{:.2f}"),
    ("HPD 95 %", "hpd95", "{:.2f}"),
    ("top 95 %", "top95", "{:.2f}"),
    ("ANLL", "anll", "{:.2f}"),
    ("minADE6", "min_ade_6", "{:.2f}"),
    ("minFDE6", "min_fde_6", "{:.2f}"),
    ("Brier-minFDE6", "brier_min_fde_6", "{:.2f}"),
    ("mode ECE", "mode_ece", "{:.3f}"),
)


# HPD level [%] -> the share of true positions its region must hold at every horizon second
HPD_TARGETS: Final[dict[int, tuple[float, float]]] = {95: (0.92, 0.98), 50: (0.45, 0.55)}


def _name(dataset: str) -> str:
    return f"{dataset_spec(dataset).title} (synthetic)"


def _measured(entries: dict[str, dict[str, Any]], dataset: str) -> dict[str, dict[str, Any]]:
    return {
        k: v
        for k, v in sorted(entries.items())
        if v.get("dataset") == dataset and isinstance(v.get("uncertainty"), dict)
    }


def _value(entry: dict[str, Any], which: str, key: str) -> float | None:
    if key == "anll":
        block = entry.get("metrics_uncalibrated" if which == "uncalibrated" else "metrics") or {}
    else:
        block = entry["uncertainty"].get(which) or {}
    value = block.get(key)
    return float(value) if isinstance(value, int | float) and math.isfinite(value) else None


def _cell(entry: dict[str, Any], key: str, fmt: str) -> str:
    raw, cal = _value(entry, "uncalibrated", key), _value(entry, "calibrated", key)
    show = [("—" if v is None else fmt.format(v)) for v in (raw, cal)]
    return show[0] if show[0] == show[1] else f"{show[0]} → {show[1]}"


def format_uncertainty(result: dict[str, Any]) -> str:
    """Plain-text lines of an evaluation's uncertainty metrics and calibration, for ``mtpgo evaluate``.

    From a :func:`~mtpgo.training.evaluate.full_evaluation` result (``raw -> calibrated`` where they
    differ).
    """
    cells = [f"{name} {_cell(result, key, fmt)}" for name, key, fmt in _COLUMNS]
    return f"uncertainty (all agents; calibration: {_fit(result)}): " + ", ".join(cells)


def _fit(entry: dict[str, Any]) -> str:
    cal = entry.get("calibration") or {}
    if cal.get("method", "identity") == "identity":
        return "none"
    scale = cal.get("cov_scale") or [math.nan]
    text = f"T {cal['temperature']:.2f}, s {min(scale):.2g}–{max(scale):.2g}"
    size = [g for g in cal.get("size_exponent") or () if g != 0.0]
    return text + (f", g {min(size):.2f}–{max(size):.2f}" if size else "")


def calibration_section(entries: dict[str, dict[str, Any]]) -> list[str]:
    """Markdown lines of the calibration section (see the module docstring)."""
    lines = [
        "## Calibration",
        "",
        "Test split, all agents, over every observed step. Each cell is **raw → calibrated** (one "
        "value: calibration changed nothing, e.g. no calibration or a metric of the means). HPD x %: "
        "share of true positions inside the mixture's x % highest-density region (a calibrated model "
        "has x %); top 95 %: inside the top component's 95 % ellipse; calibration: the fitted weight "
        "temperature T and the ranges of the per-step covariance scales s and size exponents g "
        "(`docs/calibration.md`). "
        "Tables II and III above give the raw mixture's ANLL and FNLL, like the paper's.",
        "",
        *calibration_targets(entries),
        "",
    ]
    header = ["model", "calibration", *(c[0] for c in _COLUMNS)]
    for ds in DATASETS:
        measured = _measured(entries, ds)
        lines += [f"### {_name(ds)}", ""]
        if not measured:
            lines += ["No entry has uncertainty metrics yet (`mtpgo calibrate --entry ID`).", ""]
            continue
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for mid, e in measured.items():
            cells = [mid, _fit(e), *(_cell(e, key, fmt) for _, key, fmt in _COLUMNS)]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _per_second(entry: dict[str, Any], level: int) -> list[float]:
    """Calibrated coverage of the ``level`` % HPD region at the last step of each horizon second."""
    unc = entry["uncertainty"]["calibrated"]
    col = [round(100 * v) for v in unc["levels"]].index(level)
    coverage = unc["hpd_coverage"]
    return [
        float(coverage[sec * _STEPS_PER_SECOND - 1][col])
        for sec in range(1, len(coverage) // _STEPS_PER_SECOND + 1)
    ]


def calibration_targets(entries: dict[str, dict[str, Any]]) -> list[str]:
    """The calibration issue's targets per data set, as Markdown bullets.

    For every learned RK4 entry trained on the corpus (tested on its unseen sites), the calibrated
    mixture's 95 % region holds 92–98 % and its 50 % region 45–55 % of the true positions at every
    horizon second (``HPD_TARGETS``), and its ANLL is no worse than the raw mixture's.
    """
    from mtpgo.models.motion import LEARNED_MOTION_MODELS

    lines = []
    for ds in DATASETS:
        learned = {m: entries.get(f"{ds}/{m}-rk4") for m in LEARNED_MOTION_MODELS}
        scored = {
            m: e
            for m, e in learned.items()
            if e is not None and trained_on_corpus(e) and isinstance(e.get("uncertainty"), dict)
        }
        if not scored:
            lines.append(f"- {ds}: not checkable yet (no learned RK4 entry trained on the corpus)")
            continue
        missing = sorted(m.upper() for m in learned if m not in scored)
        tail = f" ({len(missing)} not trained on the corpus: {', '.join(missing)})" if missing else ""
        for level, (low, high) in HPD_TARGETS.items():
            bad = []
            for m, e in scored.items():
                per_second = _per_second(e, level)
                out = [f"{v:.3f} at {sec} s" for sec, v in enumerate(per_second, 1) if not low <= v <= high]
                if out:
                    bad.append(f"{m.upper()} " + ", ".join(out))
            verdict = "met" if not bad else f"NOT met ({len(bad)} of {len(scored)}): " + "; ".join(bad)
            lines.append(
                f"- {ds}, unseen sites: the calibrated {level} % region of every learned RK4 model holds "
                f"{low * 100:.0f}–{high * 100:.0f} % at every horizon second: {verdict}{tail}"
            )
        worse = []
        for m, e in scored.items():
            raw, cal = _value(e, "uncalibrated", "anll"), _value(e, "calibrated", "anll")
            if raw is not None and cal is not None and cal > raw:
                worse.append(f"{m.upper()} {raw:.3f} → {cal:.3f}")
        verdict = "met" if not worse else "NOT met: " + "; ".join(worse)
        lines.append(f"- {ds}, unseen sites: calibrated ANLL no worse than raw: {verdict}{tail}")
    return lines


def _figure(dataset: str, model_id: str, entry: dict[str, Any], path: Path) -> bool:
    unc = entry["uncertainty"]
    levels = unc["calibrated"].get("levels") or []
    fig, ax = plt.subplots(figsize=(5, 4))
    ax.plot([0, 1], [0, 1], color="0.6", lw=0.8)
    drawn = False
    for which, style in (("calibrated", "-"), ("uncalibrated", "--")):
        coverage = unc[which].get("hpd_coverage") or []
        for sec in range(1, len(coverage) // _STEPS_PER_SECOND + 1):
            row = coverage[sec * _STEPS_PER_SECOND - 1]
            colour = plt.get_cmap("viridis")((sec - 1) / 4)
            label = f"{sec} s" if which == "calibrated" else None
            ax.plot(levels, row, style, color=colour, lw=1.2, label=label)
            drawn = True
    ax.set_xlabel("nominal HPD level")
    ax.set_ylabel("share of true positions inside")
    ax.set_title(f"{_name(dataset)}: {model_id}\n(solid: calibrated, dashed: raw)", fontsize=9)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, title="horizon", title_fontsize=8)
    fig.tight_layout()
    if drawn:
        fig.savefig(path, dpi=80)
    plt.close(fig)
    return drawn


def calibration_figures(entries: dict[str, dict[str, Any]], img: Path) -> list[str]:
    """Draw ``calibration_<dataset>.png`` per data set that has a measured learned entry; the names."""
    out = []
    for ds in DATASETS:
        learned = {
            k: v
            for k, v in _measured(entries, ds).items()
            if v.get("motion") not in ("cv", "ca") and isinstance((v.get("metrics") or {}).get("ade"), float)
        }
        if not learned:
            continue
        best_id, best = min(learned.items(), key=lambda kv: kv[1]["metrics"]["ade"])
        name = f"calibration_{ds}.png"
        try:
            if _figure(ds, best_id, best, Path(img) / name):
                out.append(name)
        except (KeyError, TypeError, ValueError) as exc:  # a malformed block must not stop the report
            log.warning("figure %s skipped: %s", name, exc)
    return out
