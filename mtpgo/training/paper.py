"""The paper's grid (Westny et al., IV 2023, Tables II and III) and its published numbers.

:func:`grid` is what ``mtpgo reproduce`` trains and ``docs/results.md`` reports: Table II (every
motion model with RK4 on both data sets, plus the baselines) and Table III (ST, 2XI and NODE2 with EF,
Heun, RK3, RK4, DOPRI5 and Adams on rounD), in priority order: the baselines (seconds each), rounD RK4
for 2XI, ST, NODE2, 1XI, then the same on highD, then the other RK4 models, then the other solvers.

Paper values are ``(ADE, FDE, MR, APDE, ANLL, FNLL)``; ``None`` where the paper has no value (the
baselines' NLL).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from mtpgo.models.motion import BASELINE_MOTION_MODELS, LEARNED_MOTION_MODELS

__all__ = [
    "BASELINES",
    "PAPER_TABLE2",
    "PAPER_TABLE3",
    "TABLE3_MOTIONS",
    "TABLE3_SOLVERS",
    "GridEntry",
    "Row",
    "grid",
]

Row = tuple[float, float, float, float, float | None, float | None]

# (dataset, motion) -> row; all with RK4
PAPER_TABLE2: Final[dict[tuple[str, str], Row]] = {
    ("highd", "ca"): (0.78, 2.63, 0.55, 0.46, None, None),
    ("highd", "cv"): (1.49, 4.01, 0.79, 0.87, None, None),
    ("highd", "1xi"): (0.25, 0.85, 0.05, 0.25, -1.74, 1.27),
    ("highd", "2xi"): (0.28, 0.92, 0.05, 0.28, -1.72, 1.57),
    ("highd", "3xi"): (0.32, 1.05, 0.06, 0.31, 4.95, 4.30),
    ("highd", "cl"): (0.32, 1.01, 0.06, 0.31, -0.68, 1.99),
    ("highd", "ct"): (0.33, 1.02, 0.07, 0.31, -0.76, 1.97),
    ("highd", "uc"): (0.28, 0.92, 0.06, 0.27, -0.84, 1.77),
    ("highd", "st"): (0.28, 0.93, 0.06, 0.27, -0.80, 1.78),
    ("highd", "node1"): (0.26, 0.89, 0.06, 0.25, -2.03, 1.32),
    ("highd", "node2"): (0.27, 0.91, 0.06, 0.26, -1.90, 1.34),
    ("round", "ca"): (4.83, 16.2, 0.95, 3.90, None, None),
    ("round", "cv"): (6.49, 17.1, 0.94, 4.25, None, None),
    ("round", "1xi"): (0.99, 3.03, 0.34, 0.60, 0.16, 3.31),
    ("round", "2xi"): (0.99, 3.10, 0.36, 0.61, -0.17, 3.83),
    ("round", "3xi"): (1.45, 4.54, 0.57, 0.96, 0.67, 4.88),
    ("round", "cl"): (1.48, 4.81, 0.65, 1.10, 1.22, 4.81),
    ("round", "ct"): (1.38, 4.04, 0.74, 0.98, 0.94, 4.40),
    ("round", "uc"): (1.29, 3.85, 0.57, 0.90, 0.93, 4.48),
    ("round", "st"): (1.24, 3.67, 0.56, 0.85, 0.68, 4.01),
    ("round", "node1"): (0.99, 3.07, 0.37, 0.63, 0.20, 3.38),
    ("round", "node2"): (0.98, 3.09, 0.35, 0.63, -0.19, 3.75),
}

# (motion, solver) -> row, rounD; the paper's RK45 is torchdiffeq's dopri5
PAPER_TABLE3: Final[dict[tuple[str, str], Row]] = {
    ("st", "ef"): (1.82, 4.97, 0.73, 1.24, 2.32, 4.71),
    ("st", "heun"): (1.23, 3.64, 0.55, 0.83, 0.74, 4.10),
    ("st", "rk3"): (1.28, 3.80, 0.58, 0.87, 0.75, 4.12),
    ("st", "rk4"): (1.24, 3.67, 0.56, 0.85, 0.68, 4.01),
    ("st", "dopri5"): (1.30, 3.84, 0.67, 0.90, 0.91, 4.42),
    ("st", "adams"): (1.24, 3.69, 0.56, 0.84, 0.73, 4.12),
    ("2xi", "ef"): (1.50, 4.18, 0.58, 0.89, 5.67, 7.10),
    ("2xi", "heun"): (0.97, 3.07, 0.34, 0.60, -0.22, 3.75),
    ("2xi", "rk3"): (0.98, 3.08, 0.35, 0.61, -0.22, 3.77),
    ("2xi", "rk4"): (0.99, 3.10, 0.36, 0.61, -0.17, 3.83),
    ("2xi", "dopri5"): (0.99, 3.09, 0.36, 0.60, -0.19, 3.77),
    ("2xi", "adams"): (1.01, 3.12, 0.39, 0.61, -0.17, 3.73),
    ("node2", "ef"): (1.90, 7.48, 0.72, 1.07, 5.84, 7.48),
    ("node2", "heun"): (1.00, 3.11, 0.35, 0.62, -0.19, 3.76),
    ("node2", "rk3"): (0.99, 3.10, 0.37, 0.62, -0.19, 3.77),
    ("node2", "rk4"): (0.98, 3.09, 0.35, 0.63, -0.19, 3.75),
    ("node2", "dopri5"): (1.10, 3.46, 0.44, 0.70, 0.24, 4.08),
    ("node2", "adams"): (0.98, 3.04, 0.35, 0.61, -0.19, 3.73),
}

TABLE3_MOTIONS: Final[tuple[str, ...]] = ("st", "2xi", "node2")
TABLE3_SOLVERS: Final[tuple[str, ...]] = ("ef", "heun", "rk3", "rk4", "dopri5", "adams")
BASELINES: Final[tuple[str, ...]] = tuple(BASELINE_MOTION_MODELS)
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
