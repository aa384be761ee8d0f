"""Turn a recording into scenes, as in the paper (down-sampling, targets, neighbours, windows).

Down-sampling. With ``factor = frameRate * DT`` (5 at 25 Hz) and ``f0`` the recording's first frame
(the smallest frame of any track: 1 in highD, 0 in rounD), the kept frames are ``f0 + g * factor``;
``g`` is the *grid index*. Every track is sampled on that one grid, so all agents of a scene share time
instants.

Samples. Prediction times are the grid indices ``g`` with ``g % stride == 0``. At each, every agent of a
vehicle class (:data:`mtpgo.data.formats.VEHICLE_CLASSES`) that is present at ``g`` and observed on at
least ``min_target_future`` of the next 25 grid steps is a target. Its neighbours are the other agents
present at ``g`` (rounD: any class; highD: the same driving direction) whose centre lies within the
radius (50 m rounD, 300 m highD) of the target's, the nearest 10 of them, nearest first. Histories cover
the last ``HISTORY_STEPS`` grid steps up to ``g`` (absent steps masked), futures the next 25 (absent
steps masked: agents that leave early have a partial ``fut_mask``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from torch_geometric.data import Data

from mtpgo.data.formats import VEHICLE_CLASSES
from mtpgo.data.readers import Recording, Track
from mtpgo.data.scenes import AgentHistory, build_scene
from mtpgo.datasets import LiveMapping, per_dataset
from mtpgo.scene import DT, HISTORY_STEPS, HORIZON_STEPS, MAX_NEIGHBOURS, dataset_spec, default_context

__all__ = [
    "NEIGHBOUR_RADIUS",
    "PREPROCESS_VERSION",
    "GridTrack",
    "PreprocessConfig",
    "downsample",
    "downsample_factor",
    "recording_scenes",
]

PREPROCESS_VERSION = 1  # bump when the scenes produced for the same inputs change
NEIGHBOUR_RADIUS: LiveMapping[str, float] = per_dataset(lambda d: d.neighbour_radius)  # [m]


@dataclass(frozen=True)
class PreprocessConfig:
    """Preprocessing parameters; together with the input files they key the cache.

    Args:
        dataset: a registered data set (:data:`mtpgo.scene.DATASET_SPECS`).
        stride: a prediction time every ``stride`` grid steps (``stride * DT`` seconds).
        seed: seed of the recording-level split.
        split: (train, val, test) fractions of the recordings, summing to 1.
        min_target_future: future steps (1..25) a target must be observed on.
        neighbour_radius: [m]; ``None`` takes :data:`NEIGHBOUR_RADIUS` of the dataset.
        max_neighbours: at most this many neighbours per scene.
        context: road context of the scenes (:data:`mtpgo.scene.DATASET_CONTEXTS`); ``None`` takes
            the data set's paper context.
    """

    dataset: str
    stride: int = 5
    seed: int = 0
    split: tuple[float, float, float] = (0.7, 0.15, 0.15)
    min_target_future: int = HORIZON_STEPS
    neighbour_radius: float | None = None
    max_neighbours: int = MAX_NEIGHBOURS
    version: int = field(default=PREPROCESS_VERSION)
    context: str | None = None

    def __post_init__(self) -> None:
        dataset_spec(self.dataset)  # a clear error for an unknown one
        if self.stride < 1:
            raise ValueError(f"stride must be >= 1, got {self.stride}")
        if not 1 <= self.min_target_future <= HORIZON_STEPS:
            raise ValueError(f"min_target_future must be in 1..{HORIZON_STEPS}, got {self.min_target_future}")
        if len(self.split) != 3 or min(self.split) < 0 or abs(sum(self.split) - 1.0) > 1e-6:
            raise ValueError(f"split must be three fractions >= 0 summing to 1, got {self.split}")
        if self.max_neighbours < 0:
            raise ValueError(f"max_neighbours must be >= 0, got {self.max_neighbours}")
        object.__setattr__(self, "split", tuple(float(f) for f in self.split))
        object.__setattr__(self, "context", default_context(self.dataset, self.context))

    @property
    def radius(self) -> float:
        """The neighbour radius [m] in effect."""
        return (
            dataset_spec(self.dataset).neighbour_radius
            if self.neighbour_radius is None
            else float(self.neighbour_radius)
        )

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready parameters (the cache key's input)."""
        return asdict(self) | {"radius": self.radius}


def downsample_factor(frame_rate: float) -> int:
    """Raw frames per grid step, ``frame_rate * DT``; it must be a whole number."""
    factor = frame_rate * DT
    if round(factor) < 1 or abs(factor - round(factor)) > 1e-6:
        raise ValueError(f"frame rate {frame_rate} Hz is not a whole multiple of 1/DT = {1 / DT:g} Hz")
    return round(factor)


@dataclass(frozen=True)
class GridTrack:
    """A track on the recording's grid: grid steps ``start .. start + len(states) - 1``."""

    track: Track
    start: int
    states: NDArray[np.float64]  # (L, 7)
    present: NDArray[np.bool_]  # (L,)

    @property
    def end(self) -> int:
        """One past the last grid step."""
        return self.start + len(self.states)

    def window(self, first: int, steps: int) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """States (steps, 7) and presence (steps,) for grid steps ``first .. first + steps - 1``."""
        states = np.zeros((steps, 7))
        present = np.zeros(steps, dtype=bool)
        lo, hi = max(first, self.start), min(first + steps, self.end)
        if lo < hi:
            states[lo - first : hi - first] = self.states[lo - self.start : hi - self.start]
            present[lo - first : hi - first] = self.present[lo - self.start : hi - self.start]
        return states, present


def downsample(recording: Recording) -> tuple[int, int, list[GridTrack]]:
    """``(f0, factor, grid_tracks)``: grid step ``g`` is raw frame ``f0 + g * factor``."""
    factor = downsample_factor(recording.frame_rate)
    f0 = min(int(t.frames[0]) for t in recording.tracks)
    out = []
    for track in recording.tracks:
        on = (track.frames - f0) % factor == 0
        if not on.any():
            continue
        g = (track.frames[on] - f0) // factor
        states = np.zeros((int(g[-1] - g[0]) + 1, 7))
        present = np.zeros(len(states), dtype=bool)
        states[g - g[0]] = track.states[on]
        present[g - g[0]] = True
        out.append(GridTrack(track, int(g[0]), states, present))
    return f0, factor, out


def _agent(gt: GridTrack, g: int, steps: int) -> AgentHistory:
    hist, hist_present = gt.window(g - steps + 1, steps)
    fut, fut_present = gt.window(g + 1, HORIZON_STEPS)
    t = gt.track
    return AgentHistory(hist, hist_present, t.length, t.width, t.agent_class, t.track_id, fut, fut_present)


def recording_scenes(recording: Recording, config: PreprocessConfig) -> list[Data]:
    """Every scene of one recording (see the module docstring for the rules), in time then track order."""
    if recording.dataset != config.dataset:
        raise ValueError(f"recording is {recording.dataset!r} but the config is for {config.dataset!r}")
    f0, factor, tracks = downsample(recording)
    if not tracks:
        return []
    steps = HISTORY_STEPS[config.dataset]
    starts = np.array([t.start for t in tracks])
    ends = np.array([t.end for t in tracks])
    is_vehicle = np.array([t.track.agent_class in VEHICLE_CLASSES for t in tracks])
    direction = np.array([t.track.driving_direction for t in tracks])
    scenes: list[Data] = []
    for g in range(0, int(ends.max()), config.stride):
        alive = np.flatnonzero((starts <= g) & (g < ends))
        alive = alive[[bool(tracks[i].present[g - tracks[i].start]) for i in alive]]
        if len(alive) == 0:
            continue
        pos = np.stack([tracks[i].states[g - tracks[i].start, :2] for i in alive])
        for k, i in enumerate(alive):
            if not is_vehicle[i]:
                continue
            _, fut_present = tracks[i].window(g + 1, HORIZON_STEPS)
            if fut_present.sum() < config.min_target_future:
                continue
            dist = np.hypot(*(pos - pos[k]).T)
            ok = (alive != i) & (dist <= config.radius) & (direction[alive] == direction[i])
            order = np.flatnonzero(ok)[np.argsort(dist[ok], kind="stable")][: config.max_neighbours]
            members = [i, *alive[order].tolist()]
            agents = [_agent(tracks[j], g, steps) for j in members]
            data, _ = build_scene(
                agents,
                recording.road_for(tracks[i].track),
                config.dataset,
                target=0,
                recording_id=recording.recording_id,
                frame=f0 + g * factor,
                context=config.context,
            )
            scenes.append(data)
    return scenes
