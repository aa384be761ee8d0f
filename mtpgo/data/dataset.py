"""Scenes stored as collated tensors (:mod:`mtpgo.collate`), a ``Dataset`` over them, and its loader.

A cache file holds the collated layout of a split as a plain ``dict[str, Tensor]`` that loads with
``torch.load(weights_only=True)``; :func:`make_loader` batches its scenes with
:func:`mtpgo.collate.collate_batch`, the collate that also builds the caches and the service's batches.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import Tensor
from torch.utils.data import DataLoader, Dataset
from torch_geometric.data import Batch, Data

from mtpgo.collate import GRAPH_KEYS, NODE_KEYS, ScenePart, collate, collate_batch
from mtpgo.scene import FEATURE_DIM, HISTORY_STEPS, HORIZON_STEPS, KINEMATICS

__all__ = ["SceneDataset", "collate_scenes", "empty_collated", "make_loader", "spread"]


def empty_collated(dataset: str) -> dict[str, Tensor]:
    """The collated layout of zero scenes of ``dataset`` (right dtypes and trailing shapes)."""
    steps, horizon, k = HISTORY_STEPS[dataset], HORIZON_STEPS, len(KINEMATICS)
    f32, i64, b = torch.float32, torch.int64, torch.bool
    shapes: dict[str, tuple[tuple[int, ...], torch.dtype]] = {
        "x": ((0, steps, FEATURE_DIM), f32),
        "hist_mask": ((0, steps), b),
        "y": ((0, horizon, k), f32),
        "fut_mask": ((0, horizon), b),
        "is_target": ((0,), b),
        "length": ((0,), f32),
        "width": ((0,), f32),
        "agent_class": ((0,), i64),
        "track_id": ((0,), i64),
        "origin": ((0, 2), torch.float64),
        "flip": ((0,), b),
        "recording_id": ((0,), i64),
        "frame": ((0,), i64),
        "ptr": ((1,), i64),
    }
    return {key: torch.zeros(shape, dtype=dtype) for key, (shape, dtype) in shapes.items()}


def collate_scenes(parts: Sequence[ScenePart], dataset: str) -> dict[str, Tensor]:
    """:func:`collate` of all attributes, where zero scenes of ``dataset`` are the empty layout."""
    parts = [p for p in parts if "ptr" not in p or len(p["ptr"]) > 1]
    return collate(parts) if parts else empty_collated(dataset)


class SceneDataset(Dataset[Data]):
    """A map-style dataset of scenes over collated tensors; items are :class:`Data` views (no copies).

    A loader fetches a batch's scenes with :meth:`__getitems__`, as one collated run that
    :func:`~mtpgo.collate.collate_batch` turns into the batch (PyG's own ``DataLoader`` does not read
    it: use :func:`make_loader`).

    Args:
        tensors: the collated layout (see the module docstring).
        dataset: ``"highd"`` or ``"round"`` (kept for the caller; sets nothing).

    Example:
        >>> ds = load_split("data_cache", "round", "train")  # doctest: +SKIP
        >>> batch = next(iter(make_loader(ds, batch_size=128, shuffle=True)))  # doctest: +SKIP
    """

    def __init__(self, tensors: Mapping[str, Tensor], dataset: str) -> None:
        missing = [k for k in (*NODE_KEYS, *GRAPH_KEYS, "ptr") if k not in tensors]
        if missing:
            raise ValueError(f"collated scenes lack {missing}")
        self.tensors = dict(tensors)
        self.dataset = dataset
        self.ptr = self.tensors["ptr"]
        n_scenes, n_nodes = len(self.ptr) - 1, int(self.ptr[-1])
        bad = [k for k in NODE_KEYS if len(self.tensors[k]) != n_nodes]
        bad += [k for k in GRAPH_KEYS if len(self.tensors[k]) != n_scenes]
        if bad:
            raise ValueError(f"collated scenes are inconsistent with ptr for {bad}")

    @classmethod
    def from_scenes(cls, scenes: Sequence[Data], dataset: str) -> SceneDataset:
        """Build from a list of scenes (e.g. :func:`mtpgo.data.preprocess.recording_scenes`)."""
        return cls(collate_scenes(scenes, dataset), dataset)

    def __len__(self) -> int:
        return len(self.ptr) - 1

    def __getitem__(self, index: int) -> Data:
        if not -len(self) <= index < len(self):
            raise IndexError(f"scene {index} out of range for {len(self)} scenes")
        index %= len(self)
        lo, hi = int(self.ptr[index]), int(self.ptr[index + 1])
        attrs: dict[str, Any] = {k: self.tensors[k][lo:hi] for k in NODE_KEYS}
        attrs |= {k: self.tensors[k][index : index + 1] for k in GRAPH_KEYS}
        return Data(**attrs)

    def __getitems__(self, indices: Sequence[int]) -> list[dict[str, Tensor]]:
        """The scenes ``indices`` as one collated run (what :class:`DataLoader` fetches a batch with).

        One gather per attribute over the scenes' node slices, instead of a :class:`Data` per scene.
        """
        n = len(self)
        idx = torch.as_tensor(indices, dtype=torch.int64).reshape(-1)
        if len(idx) and not bool(((idx >= -n) & (idx < n)).all()):
            raise IndexError(f"scenes {indices} out of range for {n} scenes")
        idx = idx % max(n, 1)
        lo = self.ptr[idx]
        sizes = self.ptr[idx + 1] - lo
        ends = sizes.cumsum(0)
        total = int(ends[-1]) if len(ends) else 0
        nodes = torch.arange(total) + torch.repeat_interleave(lo - (ends - sizes), sizes)
        run = {k: self.tensors[k][nodes] for k in NODE_KEYS} | {k: self.tensors[k][idx] for k in GRAPH_KEYS}
        run["ptr"] = torch.cat([torch.zeros(1, dtype=torch.int64), ends])
        return [run]

    @property
    def num_agents(self) -> int:
        """Total number of agents over all scenes."""
        return int(self.ptr[-1])

    def __repr__(self) -> str:
        return f"SceneDataset({self.dataset!r}, scenes={len(self)}, agents={self.num_agents})"


def spread(total: int, n: int) -> list[int]:
    """``n`` indices spread evenly over ``range(total)`` (all of them when ``n >= total``).

    A sample of a split over all its recordings (splits are ordered by recording).
    """
    if n >= total:
        return list(range(total))
    return [(i * total) // n for i in range(n)] if n > 0 else []


def make_loader(
    dataset: Dataset[Any],
    batch_size: int = 128,
    shuffle: bool = False,
    seed: int | None = None,
    **kwargs: Any,
) -> DataLoader[Batch]:
    """A loader batching scenes into one graph batch each (:func:`collate_batch`).

    Args:
        dataset: scenes (a :class:`SceneDataset`, a ``Subset`` of one, or any dataset of :class:`Data`).
        batch_size: scenes per batch (paper: 128).
        shuffle: reshuffle every epoch.
        seed: seed of the shuffling generator (reproducible order); ``None`` uses torch's global RNG.
        **kwargs: passed to the loader (``sampler``, ``num_workers``, ``drop_last``, ...).
    """
    generator = None if seed is None else torch.Generator().manual_seed(seed)
    return DataLoader(
        dataset, batch_size, shuffle=shuffle, generator=generator, collate_fn=collate_batch, **kwargs
    )
