"""Where on a roundabout the prediction error lies: ADE by the phase of each agent's future path.

Every agent of every scene is put in one phase by its distance ``r`` to the roundabout centre over the
observed future (``y``) and at t0 (the ``r`` feature), with the ring taken to end at ``ring_edge``:

- ``approach``: never on the ring within the horizon, ending closer to the centre than at t0 (or
  less than ``STILL`` farther: vehicles waiting at the yield line);
- ``departure``: never on the ring, ending farther away (driving out along an exit arm);
- ``enters ring``: off the ring at t0, on it at the horizon's end;
- ``on ring``: on the ring at t0 and at the end (it may pass exits without taking them);
- ``leaves ring``: on the ring at some future step, off it at the end (it took an exit).

The ADE and contributions per phase are :func:`mtpgo.training.breakdown.class_ade`'s.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any, Final

import torch
from torch import Tensor
from torch.utils.data import Dataset
from torch_geometric.data import Batch, Data

from mtpgo.models.predictor import MTPGO
from mtpgo.scene import FEATURES
from mtpgo.training.breakdown import class_ade
from mtpgo.training.paper import BASELINES
from mtpgo.training.store import entry_context

__all__ = ["PHASES", "RING_MARGIN", "STILL", "classify_phases", "phase_ade", "phase_section"]

PHASES: Final[tuple[str, ...]] = ("approach", "departure", "enters ring", "on ring", "leaves ring")
RING_MARGIN: Final[float] = 3.0  # m beyond the ring's outer edge counted as on it (entry/exit curves)
STILL: Final[float] = 0.5  # m: an agent off the ring that ends less than this farther out is approaching

_R = FEATURES["round"].index("r")
_THETA = FEATURES["round"].index("theta")


def classify_phases(r0: Tensor, r_future: Tensor, fut_mask: Tensor, ring_edge: float) -> Tensor:
    """Phase index into :data:`PHASES` per agent, ``-1`` for agents never observed in the future.

    Args:
        r0: (N,) distance to the centre at t0 [m].
        r_future: (N, H) distance to the centre at the future steps [m].
        fut_mask: (N, H) future step observed.
        ring_edge: distance up to which a position counts as on the ring [m].
    """
    on = (r_future < ring_edge) & fut_mask
    steps = torch.arange(fut_mask.shape[1], device=fut_mask.device).expand_as(fut_mask)
    last = torch.where(fut_mask, steps, -1).amax(dim=1)  # last observed step, -1 if none
    idx = last.clamp(min=0)[:, None]
    on_end = on.gather(1, idx)[:, 0]
    r_end = r_future.gather(1, idx)[:, 0]
    ever = on.any(dim=1)
    phase = torch.where(r_end < r0 + STILL, 0, 1)  # approach / departure
    phase = torch.where(ever & on_end & (r0 >= ring_edge), 2, phase)
    phase = torch.where(ever & on_end & (r0 < ring_edge), 3, phase)
    phase = torch.where(ever & ~on_end, 4, phase)
    return torch.where(last >= 0, phase, -1)


def phase_ade(
    model: MTPGO, dataset: Dataset[Data] | Iterable[Data], ring_edge: float, batch_size: int = 128
) -> dict[str, dict[str, float]]:
    """:func:`~mtpgo.training.breakdown.class_ade` by :data:`PHASES`.

    ``dataset`` holds rounD scenes (features ``r``, ``theta`` about the roundabout centre).
    """

    def classify(batch: Batch) -> Tensor:
        last = batch.x[:, -1].double()
        r0, theta0 = last[:, _R], last[:, _THETA]
        centre = last[:, :2] - torch.stack([r0 * torch.cos(theta0), r0 * torch.sin(theta0)], dim=-1)
        r_future = (batch.y[..., :2].double() - centre[:, None]).norm(dim=-1)
        return classify_phases(r0, r_future, batch.fut_mask, ring_edge)

    return class_ade(model, dataset, PHASES, classify, batch_size)


def phase_section(entries: dict[str, dict[str, Any]], store: Path, root: Path) -> list[str]:
    """The results' Markdown section: rounD test ADE by phase.

    For the baselines in the store and the best learned entry of the paper's road context (the standard
    test split's).
    """
    from mtpgo.data.cache import load_split
    from mtpgo.data.synth.scenarios import RoundaboutScenario, get_scenario
    from mtpgo.models.build import load_checkpoint
    from mtpgo.training.standard import STANDARD, cache_dir

    head = ["## rounD (synthetic): where the error lies", ""]
    # models that read the standard test split's features (the paper's context)
    learned = {
        k: v
        for k, v in entries.items()
        if v["dataset"] == "round" and v["motion"] not in BASELINES and entry_context(v) == "centre"
    }
    ids = [f"round/{b}-rk4" for b in BASELINES if f"round/{b}-rk4" in entries]
    if not learned or not ids:
        return [*head, "Not available: the store lacks the rounD baselines or learned models.", ""]
    best = min(learned, key=lambda k: learned[k]["metrics"]["ade"])
    ids.append(best)
    try:
        data = load_split(cache_dir(root), "round", "test")
    except (OSError, ValueError) as exc:
        return [*head, f"Not available: the standard rounD test split could not be read ({exc}).", ""]
    scenario = get_scenario(STANDARD["round"].scenario)
    assert isinstance(scenario, RoundaboutScenario)
    edge = scenario.diameter / 2.0 + RING_MARGIN
    results = {i: phase_ade(load_checkpoint(store / f"{i}.pt")[0], data, edge) for i in ids}
    names = [*(entries[i]["motion"].upper() for i in ids[:-1]), best]
    rows = ["| phase | agents | " + " | ".join(f"{n} ADE (contribution)" for n in names) + " |"]
    rows.append("|---" * (2 + len(ids)) + "|")
    first = results[ids[0]]
    for phase in PHASES:
        cells = [f"{results[i][phase]['ade']:.2f} ({results[i][phase]['contribution']:.2f})" for i in ids]
        rows.append(f"| {phase} | {first[phase]['share']:.0%} | " + " | ".join(cells) + " |")
    totals = [f"{sum(r['contribution'] for r in results[i].values()):.2f}" for i in ids]
    rows.append("| all | 100% | " + " | ".join(totals) + " |")
    text = (
        "Test ADE (top-weight component) by the phase of each agent's future path (`mtpgo.training.phases`: "
        f"on the ring means within {edge:g} m of the centre, the ring's outer edge plus {RING_MARGIN:g} m); "
        "a contribution is the phase's ADE times its share of the agents, so a column's contributions add "
        "up to its ADE. The exit decisions are in *leaves ring* (an exit taken) and *on ring* (exits "
        "passed); *approach* and *departure* never touch the ring."
    )
    return [*head, text, "", *rows, ""]
