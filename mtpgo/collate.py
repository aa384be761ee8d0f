"""The collated layout of many scenes, and the one collate that builds it.

Collated layout: every node attribute of :mod:`mtpgo.scene` concatenated over the scenes (first
dimension ``N``, the total number of agents), every graph attribute concatenated (first dimension
``S``, the number of scenes), and ``ptr`` (S + 1,) int64: scene ``i`` owns nodes ``ptr[i]:ptr[i + 1]``.

:func:`collate` concatenates contiguous runs of scenes (single scenes or collated ones) into that
layout. It builds the data caches, the training and evaluation batches (:func:`collate_batch`, the
loaders' ``collate_fn``) and the service's request batches, so that the three cannot drift apart.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TypeAlias

import torch
from torch import Tensor
from torch_geometric.data import Batch, Data

__all__ = [
    "GRAPH_KEYS",
    "NODE_KEYS",
    "SCENE_KEYS",
    "ScenePart",
    "batch_of",
    "collate",
    "collate_batch",
    "scene_index",
]

NODE_KEYS: tuple[str, ...] = (
    "x",
    "hist_mask",
    "y",
    "fut_mask",
    "is_target",
    "length",
    "width",
    "agent_class",
    "track_id",
)
GRAPH_KEYS: tuple[str, ...] = ("origin", "flip", "recording_id", "frame")
SCENE_KEYS: tuple[str, ...] = NODE_KEYS + GRAPH_KEYS

# one scene or a run of collated scenes: a :class:`Data` or a mapping of its attributes
ScenePart: TypeAlias = Data | Mapping[str, Tensor]


def collate(parts: Sequence[ScenePart], keys: Sequence[str] = SCENE_KEYS) -> dict[str, Tensor]:
    """The collated layout of ``parts`` in order: ``keys`` concatenated, and ``ptr``.

    Args:
        parts: contiguous runs of scenes, each one scene (node attributes ``(n, ...)``, graph attributes
            ``(1, ...)``) or collated scenes with their ``ptr``.
        keys: the attributes to keep (:data:`SCENE_KEYS`: all); at least one node attribute.

    Raises:
        ValueError: no parts, or no node attribute among ``keys``.
    """
    if not parts:
        raise ValueError("collate needs at least one scene")
    node_key = next((k for k in keys if k in NODE_KEYS), None)
    if node_key is None:
        raise ValueError(f"collate needs a node attribute among {tuple(keys)}")
    out = {key: torch.cat([p[key] for p in parts]) for key in keys}
    sizes = [0]
    for p in parts:
        if "ptr" in p:
            sizes.extend(p["ptr"].diff().tolist())
        else:
            sizes.append(p[node_key].shape[0])
    out["ptr"] = torch.tensor(sizes, dtype=torch.int64).cumsum(0)
    return out


def scene_index(ptr: Tensor) -> Tensor:
    """(N,) int64: the scene of every node of collated scenes with ``ptr`` (PyG's ``batch``)."""
    return torch.repeat_interleave(torch.arange(len(ptr) - 1), ptr.diff())


def batch_of(collated: Mapping[str, Tensor]) -> Batch:
    """Collated scenes as the PyG ``Batch`` the model reads: their tensors, ``ptr`` and ``batch``."""
    return Batch(**collated, batch=scene_index(collated["ptr"]))


def collate_batch(parts: Sequence[ScenePart]) -> Batch:
    """The graph batch of ``parts``: :func:`batch_of` :func:`collate` (a loader's ``collate_fn``)."""
    return batch_of(collate(parts))
