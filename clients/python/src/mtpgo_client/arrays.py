"""Build a scene from numpy arrays (the ``numpy`` extra: ``pip install 'mtpgo-client[numpy]'``).

The way back, from a response to arrays, is :meth:`AgentPrediction.weights`, :meth:`~AgentPrediction.means`
and :meth:`~AgentPrediction.covariances`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Literal

from pydantic import TypeAdapter

from mtpgo_client._numpy import numpy
from mtpgo_client.types.scene import AgentId, AgentInput, RoadContext, SceneInput, State

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["scene_from_arrays"]

_ROAD: TypeAdapter[Any] = TypeAdapter(RoadContext)
_PER_AGENT_2D = ("velocities", "accelerations")


def _per_agent(value: Any, n: int, name: str) -> list[Any]:
    if isinstance(value, str) or not isinstance(value, Sequence | numpy().ndarray):
        return [value] * n
    items = list(value)
    if len(items) != n:
        raise ValueError(f"{name} has {len(items)} entries for {n} agents")
    return items


def _optional(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def scene_from_arrays(
    t: ArrayLike,
    positions: ArrayLike,
    *,
    road: RoadContext | Mapping[str, Any],
    lengths: float | ArrayLike,
    widths: float | ArrayLike,
    ids: Sequence[AgentId] | None = None,
    classes: str | Sequence[str] = "car",
    velocities: ArrayLike | None = None,
    accelerations: ArrayLike | None = None,
    headings: ArrayLike | None = None,
    y_axis: Literal["up", "down"] = "up",
    scene_id: str | None = None,
    target: AgentId | None = None,
    model: str | None = None,
) -> SceneInput:
    """A :class:`SceneInput` from per-agent arrays on one common time grid.

    A state whose position is not finite is left out, so an agent that entered the scene late is given
    by NaN-padding the front of its rows; a non-finite velocity, acceleration or heading is sent as
    omitted (the service estimates it from positions). Every agent's last state must be at ``t[-1]``.

    Args:
        t: time stamps [s], shape ``(T,)``, uniform at 0.2 s or finer, increasing.
        positions: vehicle centres [m], shape ``(N, T, 2)``.
        road: a :class:`HighwayRoad` or :class:`RoundaboutRoad` (or its JSON dict).
        lengths: vehicle lengths [m], a scalar or shape ``(N,)``.
        widths: vehicle widths [m], a scalar or shape ``(N,)``.
        ids: agent ids (default ``0 .. N-1``).
        classes: one class for all or one per agent (``car``, ``truck``, ...).
        velocities: ``(vx, vy)`` [m/s], shape ``(N, T, 2)``; estimated by the service when omitted.
        accelerations: ``(ax, ay)`` [m/s^2], shape ``(N, T, 2)``.
        headings: yaw [rad], shape ``(N, T)``.
        y_axis: ``up`` or ``down``, the direction of the frame's y axis.
        scene_id: echoed back in the response.
        target: agent anchoring the model's scene frame (default: the first).
        model: model id for this scene.

    Raises:
        ValueError: an array of the wrong shape, or an agent without a single finite position.
    """
    np = numpy()
    times = np.asarray(t, dtype=float)
    pos = np.asarray(positions, dtype=float)
    if times.ndim != 1 or pos.ndim != 3 or pos.shape[1:] != (times.shape[0], 2):
        raise ValueError(f"need t (T,) and positions (N, T, 2); got t {times.shape}, positions {pos.shape}")
    n, steps = pos.shape[:2]
    extra: dict[str, Any] = {}
    for name, value in (("velocities", velocities), ("accelerations", accelerations), ("headings", headings)):
        if value is None:
            continue
        arr = np.asarray(value, dtype=float)
        want = (n, steps, 2) if name in _PER_AGENT_2D else (n, steps)
        if arr.shape != want:
            raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
        extra[name] = arr
    agent_ids = list(ids) if ids is not None else list(range(n))
    if len(agent_ids) != n:
        raise ValueError(f"ids has {len(agent_ids)} entries for {n} agents")
    lens, wids = _per_agent(lengths, n, "lengths"), _per_agent(widths, n, "widths")
    kinds = _per_agent(classes, n, "classes")
    agents = []
    for i in range(n):
        history = []
        for k in range(steps):
            if not np.isfinite(pos[i, k]).all():
                continue
            state: dict[str, Any] = {"t": float(times[k]), "x": float(pos[i, k, 0]), "y": float(pos[i, k, 1])}
            if "velocities" in extra:
                state["vx"], state["vy"] = (_optional(v) for v in extra["velocities"][i, k])
            if "accelerations" in extra:
                state["ax"], state["ay"] = (_optional(v) for v in extra["accelerations"][i, k])
            if "headings" in extra:
                state["heading"] = _optional(extra["headings"][i, k])
            history.append(State(**state))
        if not history:
            raise ValueError(f"agent {agent_ids[i]!r} (row {i}) has no finite position")
        agents.append(
            AgentInput.model_validate(
                {
                    "id": agent_ids[i],
                    "class": kinds[i],
                    "length": float(lens[i]),
                    "width": float(wids[i]),
                    "history": history,
                }
            )
        )
    return SceneInput(
        id=scene_id,
        road=_ROAD.validate_python(road),
        y_axis=y_axis,
        agents=agents,
        target=target,
        model=model,
    )
