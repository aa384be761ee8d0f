"""Scenes stored as collated tensors, a ``Dataset`` of :class:`Data` over them, and the PyG loader.

Collated layout (what a cache file holds, a plain ``dict[str, Tensor]`` that loads with
``torch.load(weights_only=True)``): every node attribute of :mod:`mtpgo.scene` concatenated over the
scenes (first dimension ``N``, the total number of agents), every graph attribute concatenated (first
dimension ``S``, the number of scenes), and ``ptr`` (S + 1,) int64: scene ``i`` owns nodes
``ptr[i]:ptr[i + 1]``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import Tensor
from torch.utils.data import Dataset
from torch_geometric.data import Data
from torch_geometric.loader import DataLoader

from mtpgo.scene import FEATURE_DIM, HISTORY_STEPS, HORIZON_STEPS, KINEMATICS

__all__ = [
    "GRAPH_KEYS",
    "NODE_KEYS",
    "SceneDataset",
    "collate_scenes",
    "concat_collated",
    "empty_collated",
    "make_loader",
    "spread",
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


def collate_scenes(scenes: Sequence[Data], dataset: str) -> dict[str, Tensor]:
    """Concatenate the scenes of ``dataset`` into the collated layout."""
    if not scenes:
        return empty_collated(dataset)
    out = {key: torch.cat([s[key] for s in scenes]) for key in NODE_KEYS + GRAPH_KEYS}
    sizes = torch.tensor([s.num_nodes for s in scenes], dtype=torch.int64)
    out["ptr"] = torch.cat([torch.zeros(1, dtype=torch.int64), sizes.cumsum(0)])
    return out


def concat_collated(parts: Sequence[Mapping[str, Tensor]], dataset: str) -> dict[str, Tensor]:
    """Concatenate collated dicts of ``dataset`` (e.g. one per recording) into one."""
    parts = [p for p in parts if len(p["ptr"]) > 1]
    if not parts:
        return empty_collated(dataset)
    out = {key: torch.cat([p[key] for p in parts]) for key in NODE_KEYS + GRAPH_KEYS}
    ptrs, offset = [torch.zeros(1, dtype=torch.int64)], 0
    for p in parts:
        ptrs.append(p["ptr"][1:] + offset)
        offset += int(p["ptr"][-1])
    out["ptr"] = torch.cat(ptrs)
    return out


class SceneDataset(Dataset[Data]):
    """A map-style dataset of scenes over collated tensors; items are :class:`Data` views (no copies).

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
    dataset: Dataset[Data],
    batch_size: int = 128,
    shuffle: bool = False,
    seed: int | None = None,
    **kwargs: Any,
) -> DataLoader:
    """A ``torch_geometric.loader.DataLoader`` batching scenes into one graph batch.

    Args:
        dataset: scenes.
        batch_size: scenes per batch (paper: 128).
        shuffle: reshuffle every epoch.
        seed: seed of the shuffling generator (reproducible order); ``None`` uses torch's global RNG.
        **kwargs: passed to the loader (``num_workers``, ``drop_last``, ...).
    """
    generator = None if seed is None else torch.Generator().manual_seed(seed)
    return DataLoader(dataset, batch_size=batch_size, shuffle=shuffle, generator=generator, **kwargs)
