"""The report's calibration section and figures, from sidecar-shaped entries."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from mtpgo.models.uncertainty import COVERAGE_LEVELS, UncertaintyAccumulator
from mtpgo.training.calibration_report import calibration_figures, calibration_section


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
