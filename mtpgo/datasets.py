"""The data-set registry: one :class:`DatasetSpec` row per data set; the per-data-set tables derive from it.

A row names everything that differs between data sets: the history length, the road class (which does
the scene-frame flip or rotation, the fallback heading, the road features and the JSON forms), the road
contexts the data set can be prepared in, the feature scale of each, the neighbour radius, the reader
of its file-format family (:data:`mtpgo.data.readers.READERS`) with the columns it reads, and a few
presentation facts. The old per-data-set tables (:data:`HISTORY_STEPS`, :data:`DATASET_CONTEXTS`, ...)
are live views of :data:`DATASET_SPECS`, so a row added at run time (as the tests do) shows in all of
them.

This module sits below :mod:`mtpgo.scene` and imports only :mod:`mtpgo.data.features` (numpy).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Final, Literal, TypeVar, overload

from mtpgo.data.features import HighwayRoad, RoadBase, RoundaboutRoad

__all__ = [
    "DATASET_SPECS",
    "ColumnType",
    "DatasetSpec",
    "LiveMapping",
    "LiveNames",
    "dataset_spec",
]

ColumnType = Literal["int", "float", "str", "floats"]  # "floats": ';'-joined list of floats
Columns = Mapping[str, Mapping[str, ColumnType]]  # file kind -> column -> type

K = TypeVar("K")
V = TypeVar("V")


@dataclass(frozen=True)
class DatasetSpec:
    """One data set.

    Args:
        name: key in configs, model ids and cache folders (``highd``).
        title: display name (``highD``).
        road: road class of its scenes (its ``wire_type`` is the service's road type).
        reader: file-format family, a key of :data:`mtpgo.data.readers.READERS`.
        history_steps: history steps ``T`` at ``DT`` spacing.
        contexts: road contexts it can be prepared in; the first is the paper's (and old checkpoints').
        feature_scale: the model's default feature divisors per road context, in ``FEATURES`` order.
        neighbour_radius: [m] within which agents are a target's neighbours.
        columns: per file kind (``tracks``, ``tracksMeta``, ``recordingMeta``) the columns the reader
            needs and their types.
        track_id: the track-id column of ``tracks`` and ``tracksMeta``.
        recording_id: the recording-id column of ``recordingMeta``.
        background: file-name suffixes of the background image, first found wins.
        corpus_context: road context the corpus is prepared in (site-invariant features).
        max_extent: [m] from the target within which the viewer's examples keep agents.
    """

    name: str
    title: str
    road: type[RoadBase]
    reader: str
    history_steps: int
    contexts: tuple[str, ...]
    feature_scale: Mapping[str, tuple[float, ...]]
    neighbour_radius: float
    columns: Columns
    track_id: str
    recording_id: str
    background: tuple[str, ...]
    corpus_context: str
    max_extent: float

    def __post_init__(self) -> None:
        if not self.contexts:
            raise ValueError(f"dataset {self.name!r}: contexts must name at least one road context")
        wrong = [c for c in self.contexts if c not in self.road.contexts]
        if wrong:
            raise ValueError(
                f"dataset {self.name!r}: {self.road.__name__} has no road context {', '.join(wrong)}; "
                f"valid: {', '.join(self.road.contexts)}"
            )
        if self.corpus_context not in self.contexts:
            raise ValueError(f"dataset {self.name!r}: corpus_context {self.corpus_context!r} not in contexts")
        missing = [c for c in self.contexts if c not in self.feature_scale]
        if missing:
            raise ValueError(f"dataset {self.name!r}: no feature_scale for {', '.join(missing)}")
        if self.history_steps < 1:
            raise ValueError(f"dataset {self.name!r}: history_steps must be >= 1, got {self.history_steps}")

    @property
    def road_type(self) -> str:
        """The road type of the wire format (``highway`` / ``roundabout``)."""
        return self.road.wire_type


_SCALE_XY: Final = (20.0, 20.0, 10.0, 10.0, 2.0, 2.0, 1.0)  # x, y [m], vx, vy [m/s], ax, ay, psi

DATASET_SPECS: dict[str, DatasetSpec] = {
    "highd": DatasetSpec(
        name="highd",
        title="highD",
        road=HighwayRoad,
        reader="highd",
        history_steps=10,  # 2 s
        contexts=("lanes",),
        feature_scale={"lanes": (*_SCALE_XY, 1.0, 1.0)},  # d_y, d_r already in [-1, 1]
        neighbour_radius=300.0,
        columns={
            "tracks": {
                "frame": "int",
                "id": "int",
                "x": "float",
                "y": "float",
                "width": "float",
                "height": "float",
                "xVelocity": "float",
                "yVelocity": "float",
                "xAcceleration": "float",
                "yAcceleration": "float",
            },
            "tracksMeta": {
                "id": "int",
                "width": "float",
                "height": "float",
                "class": "str",
                "drivingDirection": "int",
            },
            "recordingMeta": {
                "id": "int",
                "frameRate": "float",
                "upperLaneMarkings": "floats",
                "lowerLaneMarkings": "floats",
            },
        },
        track_id="id",
        recording_id="id",
        background=("_highway.png", "_highway.jpg"),
        corpus_context="lanes",
        max_extent=150.0,
    ),
    "round": DatasetSpec(
        name="round",
        title="rounD",
        road=RoundaboutRoad,
        reader="round",
        history_steps=15,  # 3 s
        contexts=("centre", "ring"),
        feature_scale={
            "centre": (*_SCALE_XY, 20.0, 1.0),  # r [m], theta [rad]
            "ring": (*_SCALE_XY, 20.0, 10.0),  # r [m], d_ring [m]
        },
        neighbour_radius=50.0,
        columns={
            "tracks": {
                "trackId": "int",
                "frame": "int",
                "xCenter": "float",
                "yCenter": "float",
                "heading": "float",
                "xVelocity": "float",
                "yVelocity": "float",
                "xAcceleration": "float",
                "yAcceleration": "float",
            },
            "tracksMeta": {"trackId": "int", "width": "float", "length": "float", "class": "str"},
            "recordingMeta": {"recordingId": "int", "frameRate": "float"},
        },
        track_id="trackId",
        recording_id="recordingId",
        background=("_background.png",),
        corpus_context="ring",
        max_extent=80.0,
    ),
}


def dataset_spec(name: str) -> DatasetSpec:
    """The registry row of ``name``.

    Raises:
        ValueError: ``name`` is not a registered data set (the message lists the valid ones).
    """
    try:
        return DATASET_SPECS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown dataset {name!r}; valid: {', '.join(DATASET_SPECS)}") from None


class LiveMapping(Mapping[K, V]):
    """A read-only mapping rebuilt from the registry on every access (so it sees rows added later)."""

    def __init__(self, build: Callable[[], Mapping[K, V]]) -> None:
        self._build = build

    def __getitem__(self, key: K) -> V:
        return self._build()[key]

    def __iter__(self) -> Iterator[K]:
        return iter(self._build())

    def __len__(self) -> int:
        return len(self._build())

    def __repr__(self) -> str:
        return repr(dict(self._build()))


class LiveNames(Sequence[str]):
    """The registered data-set names, in registry order, as a live read-only sequence."""

    @overload
    def __getitem__(self, index: int) -> str: ...
    @overload
    def __getitem__(self, index: slice) -> Sequence[str]: ...
    def __getitem__(self, index: int | slice) -> str | Sequence[str]:
        return tuple(DATASET_SPECS)[index]

    def __len__(self) -> int:
        return len(DATASET_SPECS)

    def __contains__(self, value: object) -> bool:
        return value in DATASET_SPECS

    def __eq__(self, other: object) -> bool:
        return tuple(self) == (tuple(other) if isinstance(other, Sequence) else other)

    def __hash__(self) -> int:
        return hash(tuple(self))

    def __repr__(self) -> str:
        return repr(tuple(DATASET_SPECS))


def per_dataset(field: Callable[[DatasetSpec], V]) -> LiveMapping[str, V]:
    """A live ``{dataset: field(spec)}`` view of the registry."""
    return LiveMapping(lambda: {name: field(spec) for name, spec in DATASET_SPECS.items()})
