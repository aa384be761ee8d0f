"""ADE broken down by a class of each agent's future path (the results' phase and manoeuvre tables).

:func:`class_ade` runs a model over a data set once and averages, per class, the paper's ADE
(:func:`mtpgo.models.metrics.agent_metrics`: the component with the largest weight) and the ADE of the
component closest to the truth. A class's *contribution* is its ADE times its share of the agents, so
the contributions add up to the overall ADE; the gap to *best component* is what a better choice among
the components would gain.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import torch
from torch import Tensor
from torch.utils.data import Dataset
from torch_geometric.data import Batch, Data

from mtpgo.data.dataset import make_loader
from mtpgo.models.losses import component_errors
from mtpgo.models.metrics import agent_metrics
from mtpgo.models.predictor import MTPGO

__all__ = ["Classifier", "class_ade"]

Classifier = Callable[[Batch], Tensor]
"""(N,) class index of each agent of a batch, ``-1`` for agents not counted."""


@torch.no_grad()
def class_ade(
    model: MTPGO,
    dataset: Dataset[Data] | Iterable[Data],
    classes: Sequence[str],
    classify: Classifier,
    batch_size: int = 128,
) -> dict[str, dict[str, float]]:
    """``{class: {"share", "ade", "best_component", "contribution", "agents"}}`` over every agent."""
    model.eval()
    n = len(classes)
    sums, best, counts = (torch.zeros(n, dtype=torch.float64) for _ in range(3))
    for batch in make_loader(dataset, batch_size=batch_size, shuffle=False):  # type: ignore[arg-type]
        pred = model(batch)
        fut, mask = batch.y[..., :2], batch.fut_mask
        ade = agent_metrics(pred.pi, pred.mean, pred.cov, fut, mask).ade.double()
        closest = component_errors(pred.mean.double(), fut.double(), mask).amin(1)
        label = classify(batch)
        seen = label >= 0
        sums.index_add_(0, label[seen], ade[seen])
        best.index_add_(0, label[seen], closest[seen])
        counts.index_add_(0, label[seen], torch.ones_like(ade[seen]))
    total = float(counts.sum())
    out: dict[str, dict[str, float]] = {}
    for i, name in enumerate(classes):
        k = float(counts[i])
        out[name] = {
            "share": k / total if total else float("nan"),
            "ade": float(sums[i]) / k if k else float("nan"),
            "best_component": float(best[i]) / k if k else float("nan"),
            "contribution": float(sums[i]) / total if total else 0.0,
            "agents": k,
        }
    return out
