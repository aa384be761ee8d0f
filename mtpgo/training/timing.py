r"""Inference time per forecast objective (the paper's Fig. 5).

One forecast objective is one target-centred scene (the target and its neighbours, all predicted),
run as a batch of one on one thread. For ``n`` test scenes with times :math:`t_i` the report gives the
mean and the 95 % confidence interval of the mean, :math:`\bar t \pm 1.96\, s / \sqrt n` (the scenes'
varying agent counts are the variation, as in the paper), plus the median, the 2.5-97.5 % range of
the single times and the mean time per agent.
"""

from __future__ import annotations

import math
import statistics
import time
from typing import Any

import torch
from torch.utils.data import Dataset
from torch_geometric.data import Data

from mtpgo.collate import collate_batch
from mtpgo.models.predictor import MTPGO

__all__ = ["inference_times", "summarize_times"]


def summarize_times(times_ms: list[float], agents: list[int]) -> dict[str, Any]:
    """Mean, 95 % CI of the mean, median, 2.5/97.5 % quantiles [ms] and per-agent mean [ms].

    Raises:
        ValueError: no times, or ``agents`` of another length.
    """
    if not times_ms or len(times_ms) != len(agents):
        raise ValueError(f"need one agent count per time, got {len(times_ms)} times, {len(agents)} counts")
    n = len(times_ms)
    mean = statistics.fmean(times_ms)
    half = 1.96 * statistics.stdev(times_ms) / math.sqrt(n) if n > 1 else 0.0
    ordered = sorted(times_ms)

    def quantile(q: float) -> float:
        return ordered[min(n - 1, max(0, round(q * (n - 1))))]

    return {
        "scenes": n,
        "mean_ms": mean,
        "ci95_ms": [mean - half, mean + half],
        "median_ms": quantile(0.5),
        "range95_ms": [quantile(0.025), quantile(0.975)],
        "per_agent_ms": sum(times_ms) / max(1, sum(agents)),
        "mean_agents": statistics.fmean(agents),
    }


@torch.inference_mode()
def inference_times(
    model: MTPGO, dataset: Dataset[Data], scenes: int = 100, warmup: int = 5
) -> dict[str, Any]:
    """Time ``model`` on the first ``scenes`` scenes of ``dataset``, one scene per call, one thread.

    Args:
        model: the model (put in eval mode).
        dataset: e.g. the test split.
        scenes: how many scenes to time (fewer if the split is smaller).
        warmup: untimed calls first.

    Returns:
        :func:`summarize_times` of the per-scene times, plus ``threads`` (1).
    """
    model.eval()
    n = min(scenes, len(dataset))  # type: ignore[arg-type]
    batches = [collate_batch([dataset[i]]) for i in range(n)]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for b in batches[: max(0, warmup)]:
            model(b)
        times, agents = [], []
        for b in batches:
            start = time.perf_counter()
            model(b)
            times.append((time.perf_counter() - start) * 1e3)
            agents.append(int(b.num_nodes))
    finally:
        torch.set_num_threads(threads)
    return summarize_times(times, agents) | {"threads": 1}
