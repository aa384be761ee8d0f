r"""Scene files of the viewer: a ``/predict`` request plus viewer-only extras, and the ADE/FDE it shows.

A scene file is a body of ``POST /predict`` (``{"scenes": [...], ...}`` or a single scene object) whose
scenes may carry one extra key, ``"viewer"``, that the service rejects (its wire models forbid unknown
fields), so the page, the CLI and :func:`split_request` strip it before posting::

    "viewer": {
        "ground_truth": [{"id": 7, "future": [[t, x, y], ...]}, ...],  # observed future per agent
        "background": {"image": "round.png", "extent": [xmin, xmax, ymin, ymax]},  # client frame [m]
        "ring": [r_inner, r_outer],            # roundabout: radii [m] of the central island and the ring
                                                # (else the road's inner_radius and outer_radius)
        "source": {...}                         # where the scene was taken from (free-form)
    }

``background.image`` is a file name relative to the scene file, an absolute path, or a ``data:`` URL.

Metrics follow :mod:`mtpgo.models.metrics`: with :math:`j^*` the component of largest weight and
:math:`K` the future steps with ground truth,

.. math::
    \mathrm{ADE} = \frac{1}{|K|}\sum_{k \in K} \|\hat x^{j^*}_k - x_k\|, \qquad
    \mathrm{FDE} = \|\hat x^{j^*}_H - x_H\| \ \text{(only when step } H \text{ is observed)}.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from mtpgo.scene import DT, HORIZON_STEPS

__all__ = [
    "VIEWER_KEY",
    "AgentTrack",
    "Background",
    "SceneView",
    "ade_fde",
    "agent_key",
    "scene_metrics",
    "scene_view",
    "split_request",
]

VIEWER_KEY: Final[str] = "viewer"
TIME_TOLERANCE: Final[float] = 1e-3  # [s] when matching ground-truth stamps to predicted ones

FloatArray = NDArray[np.float64]


def agent_key(agent_id: int | str) -> str:
    """The key agent ids are matched by (the JSON text of an id: ``7`` and ``"7"`` are the same key)."""
    return str(agent_id)


def split_request(doc: Mapping[str, Any]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Split a scene file into the ``/predict`` body and the viewer extras of each scene.

    Args:
        doc: a ``/predict`` body (``{"scenes": [...]}`` or one scene object), scenes optionally with
            a ``"viewer"`` key.

    Returns:
        ``(body, extras)``: a deep copy of ``doc`` in the ``{"scenes": [...]}`` form without any
        ``"viewer"`` key, and one extras dict per scene (empty where a scene has none).

    Raises:
        ValueError: ``doc`` is neither form, or a scene is not an object.
    """
    if "scenes" in doc:
        body = copy.deepcopy(dict(doc))
    elif "agents" in doc:
        body = {"scenes": [copy.deepcopy(dict(doc))]}
    else:
        raise ValueError(f"a scene file needs 'scenes' or 'agents' at the top level, got keys {sorted(doc)}")
    body.pop(VIEWER_KEY, None)
    scenes = body["scenes"]
    if not isinstance(scenes, list) or not scenes:
        raise ValueError("'scenes' must be a non-empty list of scene objects")
    extras = []
    for i, scene in enumerate(scenes):
        if not isinstance(scene, dict):
            raise ValueError(f"scenes[{i}] must be an object, got {type(scene).__name__}")
        extra = scene.pop(VIEWER_KEY, None) or {}
        if not isinstance(extra, dict):
            raise ValueError(f"scenes[{i}].viewer must be an object, got {type(extra).__name__}")
        extras.append(extra)
    return body, extras


@dataclass(frozen=True)
class AgentTrack:
    """One agent's observed history (client frame) and, when known, its observed future."""

    id: int | str
    agent_class: str
    length: float
    width: float
    t: FloatArray  # (n,) [s]
    xy: FloatArray  # (n, 2) [m]
    heading: float  # yaw at t0 [rad], atan2 convention of the client frame
    future_t: FloatArray | None = None  # (m,) [s]
    future_xy: FloatArray | None = None  # (m, 2) [m]


@dataclass(frozen=True)
class Background:
    """A road image and where it lies: ``extent = (xmin, xmax, ymin, ymax)`` in the client frame [m]."""

    image: str
    extent: tuple[float, float, float, float]


@dataclass(frozen=True)
class SceneView:
    """What the viewer draws of one scene."""

    id: str | None
    road: dict[str, Any]
    y_axis: str
    agents: tuple[AgentTrack, ...]
    target: str  # agent_key of the target
    t0: float
    background: Background | None = None
    ring: tuple[float, float] | None = None
    source: dict[str, Any] = field(default_factory=dict)

    @property
    def road_type(self) -> str:
        """``highway`` or ``roundabout``."""
        return str(self.road["type"])

    @property
    def has_ground_truth(self) -> bool:
        """Whether any agent has an observed future."""
        return any(a.future_t is not None and a.future_t.size for a in self.agents)


def _heading(states: list[Mapping[str, Any]], xy: FloatArray) -> float:
    last = states[-1].get("heading")
    if last is not None:
        return float(last)
    if states[-1].get("vx") is not None and states[-1].get("vy") is not None:
        vx, vy = float(states[-1]["vx"]), float(states[-1]["vy"])
        if math.hypot(vx, vy) > 1e-6:
            return math.atan2(vy, vx)
    steps = np.diff(xy, axis=0)
    moving = np.nonzero(np.hypot(steps[:, 0], steps[:, 1]) > 1e-6)[0]
    if moving.size == 0:
        return 0.0
    dx, dy = steps[moving[-1]]
    return math.atan2(float(dy), float(dx))


def _track(agent: Mapping[str, Any], truth: Mapping[str, Any] | None) -> AgentTrack:
    states = list(agent["history"])
    xy = np.array([[s["x"], s["y"]] for s in states], dtype=np.float64).reshape(-1, 2)
    future_t = future_xy = None
    if truth is not None:
        rows = np.array(truth["future"], dtype=np.float64).reshape(-1, 3)
        future_t, future_xy = rows[:, 0], rows[:, 1:]
    return AgentTrack(
        id=agent["id"],
        agent_class=str(agent.get("class", agent.get("agent_class", "car"))),
        length=float(agent["length"]),
        width=float(agent["width"]),
        t=np.array([s["t"] for s in states], dtype=np.float64),
        xy=xy,
        heading=_heading(states, xy),
        future_t=future_t,
        future_xy=future_xy,
    )


def _background(spec: Mapping[str, Any]) -> Background:
    extent = [float(v) for v in spec["extent"]]
    if len(extent) != 4 or extent[0] >= extent[1] or extent[2] >= extent[3]:
        raise ValueError(f"viewer.background.extent must be [xmin, xmax, ymin, ymax], got {spec['extent']}")
    return Background(str(spec["image"]), (extent[0], extent[1], extent[2], extent[3]))


def scene_view(doc: Mapping[str, Any], index: int = 0) -> SceneView:
    """The drawable view of scene ``index`` of a scene file (see the module docstring).

    Raises:
        ValueError: ``index`` out of range, or the file is not a scene file.
        KeyError: a scene lacks a required field (``road``, ``agents``, an agent's ``history``...).
    """
    body, extras = split_request(doc)
    scenes = body["scenes"]
    if not 0 <= index < len(scenes):
        raise ValueError(f"scene index {index} out of range: the file has {len(scenes)} scenes")
    scene, extra = scenes[index], extras[index]
    truths = {agent_key(g["id"]): g for g in extra.get("ground_truth", [])}
    agents = tuple(_track(a, truths.get(agent_key(a["id"]))) for a in scene["agents"])
    target = scene.get("target")
    background = extra.get("background")
    road = scene["road"]
    ring = extra.get("ring")
    if not ring and road.get("inner_radius") is not None:  # the ring the request itself gives
        ring = (road["inner_radius"], road["outer_radius"])
    return SceneView(
        id=scene.get("id"),
        road=dict(scene["road"]),
        y_axis=str(scene.get("y_axis", "up")),
        agents=agents,
        target=agent_key(target if target is not None else agents[0].id),
        t0=max(float(a.t[-1]) for a in agents),
        background=_background(background) if background else None,
        ring=(float(ring[0]), float(ring[1])) if ring else None,
        source=dict(extra.get("source", {})),
    )


def _best_means(agent_prediction: Mapping[str, Any]) -> FloatArray:
    best = max(agent_prediction["components"], key=lambda c: float(c["weight"]))
    return np.asarray(best["means"], dtype=np.float64).reshape(-1, 2)


def ade_fde(
    agent_prediction: Mapping[str, Any], timestamps: Sequence[float], truth: AgentTrack
) -> tuple[float | None, float | None]:
    """ADE and FDE [m] of one agent's largest-weight component against its observed future.

    Args:
        agent_prediction: one ``agents[i]`` entry of a ``/predict`` scene (``components`` with
            ``weight`` and ``means`` (H, 2)).
        timestamps: (H,) times of the predicted steps [s].
        truth: the agent, with ``future_t``/``future_xy``.

    Returns:
        ``(ade, fde)``; ``ade`` is None without any matching step, ``fde`` without the last step.
    """
    if truth.future_t is None or truth.future_xy is None or not truth.future_t.size:
        return None, None
    means = _best_means(agent_prediction)
    stamps = np.asarray(timestamps, dtype=np.float64)
    gap = np.abs(truth.future_t[:, None] - stamps[None, :])  # (m, H)
    step = gap.argmin(axis=1)
    hit = gap[np.arange(step.size), step] <= TIME_TOLERANCE
    if not hit.any():
        return None, None
    errors = np.hypot(*(means[step[hit]] - truth.future_xy[hit]).T)
    ade = float(errors.mean())
    last = stamps.size - 1
    final = np.nonzero(step[hit] == last)[0]
    fde = float(errors[final[0]]) if final.size else None
    return ade, fde


def scene_metrics(view: SceneView, prediction: Mapping[str, Any]) -> dict[str, float | int | None]:
    """Mean ADE/FDE [m] over the agents of one predicted scene that have ground truth.

    Args:
        view: the scene (with ground truth).
        prediction: one ``scenes[i]`` entry of a ``/predict`` response.

    Returns:
        ``{"ade", "fde", "agents", "final_agents", "target_ade", "target_fde"}``: means over the
        agents with any observed step (ADE) and with the last step observed (FDE), their counts, and
        the target's own values (None where undefined).
    """
    tracks = {agent_key(a.id): a for a in view.agents}
    stamps = prediction.get("timestamps") or [view.t0 + DT * (k + 1) for k in range(HORIZON_STEPS)]
    ades: list[float] = []
    fdes: list[float] = []
    target: tuple[float | None, float | None] = (None, None)
    for agent in prediction["agents"]:
        track = tracks.get(agent_key(agent["id"]))
        if track is None:
            continue
        ade, fde = ade_fde(agent, stamps, track)
        if ade is not None:
            ades.append(ade)
        if fde is not None:
            fdes.append(fde)
        if agent_key(agent["id"]) == view.target:
            target = (ade, fde)
    return {
        "ade": float(np.mean(ades)) if ades else None,
        "fde": float(np.mean(fdes)) if fdes else None,
        "agents": len(ades),
        "final_agents": len(fdes),
        "target_ade": target[0],
        "target_fde": target[1],
    }
