"""Synthetic scenes in the :mod:`mtpgo.scene` layout: model warm-up, tests and benchmarks.

The agents drive at constant velocity with small random accelerations; their histories and futures
are ragged the way real data is (late appearance, gaps, early exit), so every masked path runs.
"""

from __future__ import annotations

import torch
from torch_geometric.data import Batch, Data

from mtpgo.collate import collate_batch
from mtpgo.scene import DT, FEATURE_DIM, HORIZON_STEPS

__all__ = ["random_batch", "random_scene"]


def random_scene(gen: torch.Generator, agents: int, history: int, horizon: int = HORIZON_STEPS) -> Data:
    """One scene of near-constant-velocity agents with a ragged history and ragged future.

    Agent 0 is the target at the origin (observed everywhere); the others appear late, have gaps,
    are only observed at t0, or leave early (by index modulo 4).

    Args:
        gen: random generator.
        agents: number of agents ``n``.
        history: history steps ``T``.
        horizon: future steps ``H``.

    Returns:
        A :class:`torch_geometric.data.Data` with every node and graph attribute of the contract.
    """
    n, t = agents, history
    speed = 4.0 + 8.0 * torch.rand(n, generator=gen)
    heading = (torch.rand(n, generator=gen) - 0.5) * 1.0
    vel = torch.stack([speed * torch.cos(heading), speed * torch.sin(heading)], dim=-1)  # (n, 2)
    p0 = torch.randn(n, 2, generator=gen) * 15.0
    p0[0] = 0.0
    times = (torch.arange(-t + 1, horizon + 1, dtype=torch.float32) * DT)[None, :, None]  # (1, t + H, 1)
    pos = p0[:, None] + vel[:, None] * times  # (n, t + H, 2)
    kin = torch.zeros(n, t + horizon, 7)
    kin[..., :2] = pos
    kin[..., 2:4] = vel[:, None]
    kin[..., 4:6] = 0.1 * torch.randn(n, t + horizon, 2, generator=gen)
    kin[..., 6] = heading[:, None]
    x = torch.zeros(n, t, FEATURE_DIM)
    x[..., :7] = kin[:, :t]
    x[..., 7:] = torch.rand(n, t, 2, generator=gen)
    hist = torch.ones(n, t, dtype=torch.bool)
    fut = torch.ones(n, horizon, dtype=torch.bool)
    for i in range(1, n):
        kind = i % 4
        if kind == 1 and t > 2:
            hist[i, : t // 2] = False  # appears late
        elif kind == 2 and t > 3:
            hist[i, 1 : t - 2] = False  # gap
            fut[i, horizon // 2 :] = False  # leaves early
        elif kind == 3:
            hist[i, :-1] = False  # only observed at t0
            fut[i, 3:5] = False  # future gap
    x = x * hist[..., None]
    y = kin[:, t:] * fut[..., None]
    return Data(
        x=x,
        hist_mask=hist,
        y=y,
        fut_mask=fut,
        is_target=torch.arange(n) == 0,
        length=4.0 + torch.rand(n, generator=gen),
        width=torch.full((n,), 1.8),
        agent_class=torch.zeros(n, dtype=torch.long),
        track_id=torch.arange(n),
        origin=torch.zeros(1, 2, dtype=torch.float64),
        flip=torch.zeros(1, dtype=torch.bool),
        recording_id=torch.zeros(1, dtype=torch.long),
        frame=torch.zeros(1, dtype=torch.long),
        num_nodes=n,
    )


def random_batch(
    seed: int, agents: tuple[int, ...] = (3, 4, 1), history: int = 6, horizon: int = HORIZON_STEPS
) -> Batch:
    """A PyG batch of ``len(agents)`` scenes with the given agent counts (see :func:`random_scene`).

    Args:
        seed: random seed (the same seed gives the same batch).
        agents: agents per scene.
        history: history steps ``T`` (must match the model's ``ModelConfig.num_history``).
        horizon: future steps ``H``.
    """
    gen = torch.Generator().manual_seed(seed)
    return collate_batch([random_scene(gen, a, history, horizon) for a in agents])
