"""The report's calibration section and figures, from sidecar-shaped entries."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from mtpgo.models.uncertainty import COVERAGE_LEVELS, UncertaintyAccumulator
from mtpgo.training.calibration_report import calibration_figures, calibration_section, calibration_targets


def _uncertainty(spread: float) -> dict[str, Any]:
    gen = torch.Generator().manual_seed(0)
    n, h = 200, 25
    mean = torch.zeros(n, 2, h, 2)
    mean[:, 1] += 1.0
    cov = torch.eye(2).expand(n, 2, h, 2, 2) * spread
    acc = UncertaintyAccumulator()
    acc.update(
        torch.full((n, 2), 0.5),
        mean,
        cov,
        torch.randn(n, h, 2, generator=gen),
        torch.ones(n, h, dtype=torch.bool),
    )
    return acc.compute()


def _entry(motion: str, ade: float, calibrated: bool) -> dict[str, Any]:
    raw = _uncertainty(0.1)
    cal = _uncertainty(1.0) if calibrated else raw
    block = (
        {"method": "fitted", "temperature": 1.2, "cov_scale": [2.0] * 25}
        if calibrated
        else {"method": "identity"}
    )
    return {
        "dataset": "round",
        "motion": motion,
        "metrics": {"ade": ade, "anll": 1.0},
        "metrics_uncalibrated": {"ade": ade, "anll": 3.0 if calibrated else 1.0},
        "uncertainty": {"calibrated": cal, "uncalibrated": raw},
        "calibration": block,
    }


def test_section_lists_measured_entries_raw_to_calibrated() -> None:
    entries = {"round/2xi-rk4": _entry("2xi", 1.0, True), "round/cv-rk4": _entry("cv", 3.0, False)}
    text = "\n".join(calibration_section(entries))
    row = next(line for line in text.splitlines() if line.startswith("| round/2xi-rk4"))
    assert "T 1.20, s 2–2" in row and "3.00 → 1.00" in row  # ANLL raw -> calibrated
    cv = next(line for line in text.splitlines() if line.startswith("| round/cv-rk4"))
    assert "| none |" in cv and "→" not in cv
    assert "No entry has uncertainty metrics yet" in text  # highD has none


def test_one_figure_per_data_set_with_a_learned_entry(tmp_path: Path) -> None:
    entries = {"round/2xi-rk4": _entry("2xi", 1.0, True), "round/cv-rk4": _entry("cv", 0.5, False)}
    assert calibration_figures(entries, tmp_path) == ["calibration_round.png"]
    assert (tmp_path / "calibration_round.png").stat().st_size > 1000
    assert len(entries["round/2xi-rk4"]["uncertainty"]["calibrated"]["levels"]) == len(COVERAGE_LEVELS)
    assert calibration_figures({}, tmp_path) == []


def _corpus_entry(motion: str, coverage_at_5s_50: float, anll: tuple[float, float]) -> dict[str, Any]:
    levels = list(COVERAGE_LEVELS)
    perfect = [list(levels) for _ in range(25)]
    cal = [list(row) for row in perfect]
    cal[24][levels.index(0.5)] = coverage_at_5s_50
    return {
        "dataset": "round",
        "motion": motion,
        "metrics": {"ade": 1.0, "anll": anll[1]},
        "metrics_uncalibrated": {"ade": 1.0, "anll": anll[0]},
        "uncertainty": {
            "calibrated": {"levels": levels, "hpd_coverage": cal},
            "uncalibrated": {"levels": levels, "hpd_coverage": perfect},
        },
        "calibration": {"method": "fitted", "temperature": 1.0, "cov_scale": [1.0] * 25},
        "training": {"data": {"source": "corpus"}},
    }


def test_targets_checked_per_horizon_second_on_corpus_entries() -> None:
    entries = {
        "round/2xi-rk4": _corpus_entry("2xi", 0.30, (1.0, 0.8)),  # 50 % region too small at 5 s
        "round/st-rk4": _corpus_entry("st", 0.50, (1.0, 1.2)),  # ANLL worse calibrated
        "round/cl-rk4": _entry("cl", 1.0, True),  # standard data: not on unseen sites
    }
    lines = calibration_targets(entries)
    text = "\n".join(lines)
    assert "- highd: not checkable yet" in text
    r95 = next(line for line in lines if "round" in line and "95 % region" in line)
    r50 = next(line for line in lines if "round" in line and "50 % region" in line)
    anll = next(line for line in lines if "round" in line and "ANLL" in line)
    assert ": met (" in r95 and "NOT met" not in r95  # both hold 95 % exactly
    assert "NOT met (1 of 2): 2XI 0.300 at 5 s" in r50 and "ST" not in r50
    assert "NOT met: ST 1.000 → 1.200" in anll
    assert all("not trained on the corpus: 1XI, 3XI, CL, CT, NODE1, NODE2, UC" in line for line in (r95, r50))
