"""Where on a highway the prediction error lies: ADE by the manoeuvre of each agent's future path.

Every agent of every scene is put in one class by its observed future (``y``) against its state at t0
(the last history step), in the highD frame (lanes along x, so a lane change is a lateral move in y):

- ``changes lane``: at some future step more than ``LANE_CHANGE`` away laterally from its t0 position
  (more than half a lane: on-ramp merges count here too);
- ``slows down``: keeps its lane, and its speed drops more than ``SPEED_BAND`` below the t0 speed at
  some future step (braking, stop-and-go waves);
- ``speeds up``: keeps its lane, never slows down so, and its speed rises more than ``SPEED_BAND``
  above the t0 speed;
- ``cruises``: keeps its lane and its speed within ``SPEED_BAND`` of the t0 speed: what a constant
  velocity model gets right.

The ADE, best-component ADE and contributions per class are :func:`mtpgo.training.breakdown.class_ade`'s.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Final

import torch
from torch import Tensor
from torch.utils.data import Dataset, Subset
from torch_geometric.data import Batch, Data

from mtpgo.data.dataset import spread
from mtpgo.models.predictor import MTPGO
from mtpgo.training.breakdown import class_ade
from mtpgo.training.generalisation import test_set_metric
from mtpgo.training.paper import BASELINES

__all__ = [
    "LANE_CHANGE",
    "MANOEUVRES",
    "SCENES",
    "SPEED_BAND",
    "classify_manoeuvres",
    "manoeuvre_ade",
    "manoeuvre_section",
]

MANOEUVRES: Final[tuple[str, ...]] = ("cruises", "slows down", "speeds up", "changes lane")
LANE_CHANGE: Final[float] = 2.0  # m lateral: more than half of the corpus's 3.25-3.75 m lanes
SPEED_BAND: Final[float] = 2.0  # m/s about the t0 speed
SCENES: Final[int] = 2000  # test scenes of the report's breakdown, evenly spread over the test set


def classify_manoeuvres(v0: Tensor, speed: Tensor, lateral: Tensor, fut_mask: Tensor) -> Tensor:
    """Class index into :data:`MANOEUVRES` per agent, ``-1`` for agents never observed in the future.

    Args:
        v0: (N,) speed at t0 [m/s].
        speed: (N, H) speed at the future steps [m/s].
        lateral: (N, H) lateral displacement from the t0 position at the future steps [m].
        fut_mask: (N, H) future step observed.
    """
    inf = torch.full_like(speed, float("inf"))
    slowest = torch.where(fut_mask, speed, inf).amin(1)
    fastest = torch.where(fut_mask, speed, -inf).amax(1)
    moved = torch.where(fut_mask, lateral.abs(), torch.zeros_like(lateral)).amax(1)
    out = torch.where(fastest > v0 + SPEED_BAND, 2, 0)
    out = torch.where(slowest < v0 - SPEED_BAND, 1, out)
    out = torch.where(moved > LANE_CHANGE, 3, out)
    return torch.where(fut_mask.any(1), out, -1)


def _classify(batch: Batch) -> Tensor:
    """:func:`classify_manoeuvres` of a batch of highD-format scenes (lanes along x)."""
    last = batch.x[:, -1].double()
    v0 = torch.linalg.vector_norm(last[:, 2:4], dim=-1)
    speed = torch.linalg.vector_norm(batch.y[..., 2:4].double(), dim=-1)
    lateral = batch.y[..., 1].double() - last[:, 1:2]
    return classify_manoeuvres(v0, speed, lateral, batch.fut_mask)


def manoeuvre_ade(
    model: MTPGO, dataset: Dataset[Data] | Iterable[Data], batch_size: int = 128
) -> dict[str, dict[str, float]]:
    """:func:`~mtpgo.training.breakdown.class_ade` by :data:`MANOEUVRES` (highD-format scenes)."""
    return class_ade(model, dataset, MANOEUVRES, _classify, batch_size)


def manoeuvre_section(entries: dict[str, dict[str, Any]], store: Path, corpus: Path | None) -> list[str]:
    """The results' Markdown section: highD ADE on the corpus's unseen sites by manoeuvre.

    For the highD baselines in the store and the learned highD RK4 entry with the lowest unseen-site ADE.
    """
    from mtpgo.data.cache import load_split
    from mtpgo.data.corpus import corpus_cache
    from mtpgo.models.build import load_checkpoint
    from mtpgo.training.store import entry_context

    head = ["## highD (synthetic): where the error lies on unseen sites", ""]

    learned = {
        k: v
        for k, v in entries.items()
        if v["dataset"] == "highd" and v["motion"] not in BASELINES and k.endswith("-rk4")
    }
    scored = {k: v for k, v in learned.items() if math.isfinite(test_set_metric(v, "unseen", "ade"))}
    ids = [f"highd/{b}-rk4" for b in BASELINES if f"highd/{b}-rk4" in entries]
    if corpus is None:
        return [*head, "Not available: no corpus given (`mtpgo reproduce --corpus`).", ""]
    if not scored or not ids:
        why = "the store lacks highD baselines or learned models scored on unseen sites"
        return [*head, f"Not available: {why}.", ""]
    top = min(scored, key=lambda k: test_set_metric(scored[k], "unseen", "ade"))
    ids.append(top)
    try:
        data = load_split(corpus_cache(corpus, "unseen"), "highd", "test", entry_context(entries[top]))
    except (OSError, ValueError) as exc:
        return [*head, f"Not available: the corpus's unseen highD sites could not be read ({exc}).", ""]
    part = Subset(data, spread(len(data), SCENES))
    results = {i: manoeuvre_ade(load_checkpoint(store / f"{i}.pt")[0], part) for i in ids}
    names = [*(entries[i]["motion"].upper() for i in ids[:-1]), top]
    rows = [
        "| manoeuvre | agents | "
        + " | ".join(f"{n} ADE (contribution)" for n in names)
        + f" | {top} best component |"
    ]
    rows.append("|---" * (3 + len(ids)) + "|")
    for cls in MANOEUVRES:
        cells = [f"{results[i][cls]['ade']:.2f} ({results[i][cls]['contribution']:.2f})" for i in ids]
        share = results[ids[0]][cls]["share"]
        closest = results[top][cls]["best_component"]
        rows.append(f"| {cls} | {share:.0%} | " + " | ".join(cells) + f" | {closest:.2f} |")
    totals = [f"{sum(r['contribution'] for r in results[i].values()):.2f}" for i in ids]
    shares = [r["share"] for r in results[top].values()]
    overall_best = sum(s * r["best_component"] for s, r in zip(shares, results[top].values(), strict=True))
    rows.append("| all | 100% | " + " | ".join(totals) + f" | {overall_best:.2f} |")
    text = (
        f"ADE (top-weight component) on {len(part)} scenes evenly spread over the corpus's unseen highD "
        f"sites, by what each agent does over the horizon (`mtpgo.training.manoeuvres`): *changes lane* "
        f"moves more than {LANE_CHANGE:g} m sideways (ramp merges included); the others keep their lane "
        f"and *slow down* or *speed up* by more than {SPEED_BAND:g} m/s against their speed at t0, or "
        "*cruise* within it. A contribution is the class's ADE times its share of the agents, so a "
        "column's contributions add up to its ADE. *Best component* is the ADE of the mixture component "
        "closest to the truth: what choosing among the components better would give."
    )
    return [*head, text, "", *rows, ""]
