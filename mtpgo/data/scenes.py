r"""Build one scene (the :mod:`mtpgo.scene` contract) from world-frame agent histories.

This is the single scene-building path: preprocessing of recordings and the prediction service both call
:func:`build_scene`, so a model sees exactly the same features in training and in production.

Frames.
    *World frame*: metres, y up (see :mod:`mtpgo.data.features`); highway travel along world +x for
    driving direction 2 and along -x for direction 1.

    *Scene frame*: the world frame translated so that the target's position at t0 is the origin, and,
    on highways with driving direction 1, rotated by 180 degrees (x -> -x and y -> -y of the world
    frame, which is x -> -x alone of highD's y-down image frame). In the scene frame the target always
    travels along +x with its left side towards +y; the rotation keeps the frame right-handed, so left
    stays left. On roundabouts the scene frame is only translated, except in the ``ring`` road
    context, where it is also rotated so that counter-clockwise travel at the target's bearing from
    the centre is +x and the centre lies towards +y (:class:`SceneFrame` ``rotation``). Without a
    rotation, with ``s = -1`` if flipped else ``+1`` and origin ``o``:

    .. math::
        p_{scene} = s (p_{world} - o), \quad v_{scene} = s\, v_{world}, \quad
        a_{scene} = s\, a_{world}, \quad \psi_{scene} = \mathrm{wrap}(\psi_{world} + \pi [s = -1])

    Road features (``d_y, d_r`` or ``r, theta``) are computed from world positions and are not
    transformed (the highway deviations are already signed relative to the travel direction).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from torch_geometric.data import Data

from mtpgo.data.features import Road, wrap_angle
from mtpgo.scene import AGENT_CLASSES, FEATURE_DIM, HORIZON_STEPS, KINEMATICS, dataset_spec, default_context

__all__ = ["AgentHistory", "SceneFrame", "build_scene", "class_index"]

_K = len(KINEMATICS)  # 7
ArrayT = TypeVar("ArrayT", np.ndarray, torch.Tensor)


def class_index(agent_class: int | str) -> int:
    """Index into :data:`mtpgo.scene.AGENT_CLASSES` of a class name (case-insensitive) or index."""
    if isinstance(agent_class, str):
        name = agent_class.strip().lower()
        if name not in AGENT_CLASSES:
            raise ValueError(f"unknown agent class {agent_class!r}; valid: {', '.join(AGENT_CLASSES)}")
        return AGENT_CLASSES.index(name)
    idx = int(agent_class)
    if not 0 <= idx < len(AGENT_CLASSES):
        raise ValueError(f"agent class index {idx} out of range 0..{len(AGENT_CLASSES) - 1}")
    return idx


@dataclass(frozen=True)
class AgentHistory:
    """One agent's observations in the world frame, sampled at ``DT`` = 0.2 s.

    Args:
        states: (T_i, 7) world-frame kinematics ``[x, y, vx, vy, ax, ay, psi]`` (m, m/s, m/s^2, rad);
            the last row is the prediction time t0. Rows where ``present`` is False are ignored.
            ``T_i`` may differ from the data set's history length: longer histories keep their last
            ``T`` rows, shorter ones are padded at the start with absent steps.
        present: (T_i,) bool, observed at that step. Must be True at t0.
        length: vehicle length [m].
        width: vehicle width [m].
        agent_class: class name or index into :data:`mtpgo.scene.AGENT_CLASSES`.
        track_id: track id in the recording (or the client's agent index).
        future: optional (H_i, 7) world-frame kinematics at t0 + (k + 1) DT; at most 25 rows are kept.
        future_present: optional (H_i,) bool; defaults to all True when ``future`` is given.
    """

    states: NDArray[np.float64]
    present: NDArray[np.bool_]
    length: float
    width: float
    agent_class: int | str
    track_id: int
    future: NDArray[np.float64] | None = None
    future_present: NDArray[np.bool_] | None = None


@dataclass(frozen=True)
class SceneFrame:
    r"""The scene frame of one scene: :math:`p_{scene} = R(-h)(p_{world} - o)`.

    ``h`` is the heading of the scene's +x axis in the world: pi where ``flip`` (highway driving
    direction 1), ``rotation`` otherwise (0 but for the roundabout ``ring`` context).

    Args:
        origin: world (x, y) [m] of the target at t0.
        flip: True where the frame is rotated by 180 degrees (highway driving direction 1).
        rotation: heading [rad] of the scene's +x axis in the world when not flipped.
    """

    origin: tuple[float, float]
    flip: bool
    rotation: float = 0.0

    @property
    def sign(self) -> float:
        """``s``: -1.0 if flipped else 1.0."""
        return -1.0 if self.flip else 1.0

    @property
    def heading(self) -> float:
        """``h``: heading [rad] of the scene's +x axis in the world frame."""
        return float(np.pi) if self.flip else self.rotation

    @classmethod
    def from_data(cls, data: Data, index: int = 0) -> SceneFrame:
        """The frame of scene ``index`` of a :class:`Data` or a PyG ``Batch`` (``origin``, ``flip``).

        Scenes do not store the ``ring`` context's rotation; this frame has none.
        """
        origin = data.origin[index].tolist()
        return cls(origin=(float(origin[0]), float(origin[1])), flip=bool(data.flip[index]))

    def _rotate(self, v: ArrayT, angle: float) -> ArrayT:
        """Vectors (..., 2) turned counter-clockwise by ``angle`` (exact for 0 and the flip)."""
        if angle == 0.0:
            return v
        c, s = float(np.cos(angle)), float(np.sin(angle))
        x, y = v[..., 0], v[..., 1]
        if isinstance(v, torch.Tensor):
            return torch.stack([c * x - s * y, s * x + c * y], dim=-1)
        return np.stack([c * x - s * y, s * x + c * y], axis=-1)

    def vec_to_scene(self, v: ArrayT) -> ArrayT:
        """World vectors (velocities, accelerations) (..., 2) -> scene vectors."""
        return v * self.sign if self.rotation == 0.0 or self.flip else self._rotate(v, -self.rotation)

    def vec_to_world(self, v: ArrayT) -> ArrayT:
        """Scene vectors (velocities, accelerations) (..., 2) -> world vectors."""
        return v * self.sign if self.rotation == 0.0 or self.flip else self._rotate(v, self.rotation)

    def to_scene(self, xy: ArrayT) -> ArrayT:
        """World positions (..., 2) -> scene positions (..., 2); numpy or torch, dtype kept."""
        shifted: ArrayT = xy - _like(self.origin, xy)
        return self.vec_to_scene(shifted)

    def to_world(self, xy: ArrayT) -> ArrayT:
        """Scene positions (..., 2) -> world positions (..., 2); numpy or torch, dtype kept."""
        world: ArrayT = self.vec_to_world(xy) + _like(self.origin, xy)
        return world

    def cov_to_world(self, cov: ArrayT) -> ArrayT:
        r"""Scene position covariances (..., 2, 2) -> world: :math:`R \Sigma R^T`.

        A rotation by 180 degrees leaves a covariance unchanged (a copy is returned).
        """
        if self.rotation == 0.0 or self.flip:
            scaled: ArrayT = cov * (self.sign * self.sign)
            return scaled
        c, s = float(np.cos(self.rotation)), float(np.sin(self.rotation))
        rot = np.array([[c, -s], [s, c]])
        if isinstance(cov, torch.Tensor):
            r = torch.as_tensor(rot, dtype=cov.dtype, device=cov.device)
            return r @ cov @ r.T
        turned: ArrayT = (rot @ cov @ rot.T).astype(cov.dtype, copy=False)
        return turned

    def angle_to_world(self, psi: ArrayT) -> ArrayT:
        """Scene yaw angles [rad] -> world yaw angles, wrapped to (-pi, pi]."""
        if self.heading == 0.0:
            return psi
        if isinstance(psi, torch.Tensor):
            wrapped = torch.remainder(psi + self.heading + np.pi, 2 * np.pi) - np.pi
            return torch.where(wrapped == -np.pi, torch.full_like(wrapped, np.pi), wrapped)
        return wrap_angle(psi + self.heading).astype(psi.dtype)


def _like(values: tuple[float, float], ref: ArrayT) -> ArrayT:
    if isinstance(ref, torch.Tensor):
        return torch.tensor(values, dtype=ref.dtype, device=ref.device)
    return np.asarray(values, dtype=ref.dtype if np.issubdtype(ref.dtype, np.floating) else np.float64)


def _check_dataset_road(dataset: str, road: Road) -> None:
    expected = dataset_spec(dataset).road
    if not isinstance(road, expected):
        raise ValueError(f"dataset {dataset!r} needs a {expected.__name__}, got {type(road).__name__}")


def _gather(
    rows: Sequence[ArrayLike | None], masks: Sequence[ArrayLike | None], steps: int, what: str, keep_end: bool
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Stack every agent's rows (n, steps, 7) and masks (n, steps); ``None`` rows are all absent."""
    exact = all(isinstance(r, np.ndarray) and r.shape == (steps, _K) for r in rows) and all(
        m is None or (isinstance(m, np.ndarray) and m.shape == (steps,)) for m in masks
    )
    if exact:  # the preprocessing path: already aligned, check everything at once
        a = np.stack(rows).astype(np.float64, copy=False)  # type: ignore[arg-type]
        m = np.stack([np.ones(steps, bool) if k is None else np.asarray(k, dtype=bool) for k in masks])
        bad = (m & ~np.isfinite(a).all(-1)).any(-1)
        if bad.any():
            raise ValueError(
                f"agent {int(np.argmax(bad))} {what} has non-finite values at steps marked present"
            )
        return a, m
    out = np.zeros((len(rows), steps, _K))
    out_m = np.zeros((len(rows), steps), dtype=bool)
    for i, (r, k) in enumerate(zip(rows, masks, strict=True)):
        if r is not None:
            out[i], out_m[i] = _align(r, k, steps, f"agent {i} {what}", keep_end=keep_end)
    return out, out_m


def _align(
    rows: ArrayLike, mask: ArrayLike | None, steps: int, name: str, *, keep_end: bool
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Fit (T_i, 7) rows and their mask to ``steps`` rows (end-aligned for histories, start for futures)."""
    a = np.asarray(rows, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != _K:
        raise ValueError(f"{name} must have shape (T, {_K}), got {a.shape}")
    m = np.ones(len(a), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if m.shape != (len(a),):
        raise ValueError(f"{name} mask must have shape ({len(a)},), got {m.shape}")
    if np.any(m & ~np.all(np.isfinite(a), axis=1)):
        raise ValueError(f"{name} has non-finite values at steps marked present")
    out = np.zeros((steps, _K))
    out_m = np.zeros(steps, dtype=bool)
    n = min(steps, len(a))
    if keep_end:
        if n:
            out[steps - n :], out_m[steps - n :] = a[len(a) - n :], m[len(a) - n :]
    else:
        out[:n], out_m[:n] = a[:n], m[:n]
    return out, out_m


def _to_scene_kinematics(states: NDArray[np.float64], frame: SceneFrame) -> NDArray[np.float64]:
    """World (..., 7) kinematics -> scene frame (positions, velocities, accelerations, yaw)."""
    out = np.empty_like(states)
    out[..., 0:2] = frame.to_scene(states[..., 0:2])
    out[..., 2:4] = frame.vec_to_scene(states[..., 2:4])
    out[..., 4:6] = frame.vec_to_scene(states[..., 4:6])
    out[..., 6] = wrap_angle(states[..., 6] - frame.heading)
    return out + 0.0  # no negative zeros


def build_scene(
    agents: Sequence[AgentHistory],
    road: Road,
    dataset: str,
    target: int = 0,
    *,
    recording_id: int = 0,
    frame: int = 0,
    context: str | None = None,
    history_steps: int | None = None,
) -> tuple[Data, SceneFrame]:
    """Build the :mod:`mtpgo.scene` layout of one scene.

    Args:
        agents: the ``n`` agents, each present at t0, in the order of the output nodes.
        road: road context in the world frame, of the data set's road class (``DatasetSpec.road``:
            :class:`~mtpgo.data.HighwayRoad` of the target's driving direction,
            :class:`~mtpgo.data.RoundaboutRoad`).
        dataset: a registered data set (:data:`mtpgo.scene.DATASET_SPECS`; sets ``T`` and the road).
        target: index of the target agent in ``agents``.
        recording_id: stored as the graph-level ``recording_id``.
        frame: frame of t0 in the 25 Hz recording, stored as the graph-level ``frame``.
        context: road context (:data:`mtpgo.scene.ROAD_CONTEXTS`); ``None`` takes the data set's
            paper context. ``ring`` needs the roundabout's ring radii.
        history_steps: history steps ``T`` of the model that reads the scene (the last ``T`` of each
            agent's states); ``None`` takes the data set's (``DatasetSpec.history_steps``).

    Returns:
        ``(data, scene_frame)``: the scene (node attributes ``x`` (n, T, 9), ``hist_mask`` (n, T),
        ``y`` (n, 25, 7), ``fut_mask`` (n, 25), ``is_target``, ``length``, ``width``, ``agent_class``,
        ``track_id``; graph attributes ``origin`` (1, 2), ``flip`` (1,), ``recording_id`` (1,),
        ``frame`` (1,)) and its :class:`SceneFrame` for mapping predictions back to the world.

    Raises:
        ValueError: unknown dataset, wrong road type, no agents, a bad target index, wrong shapes,
            non-finite present values, or an agent absent at t0.
    """
    _check_dataset_road(dataset, road)
    context = default_context(dataset, context)
    if not agents:
        raise ValueError("a scene needs at least one agent")
    if not 0 <= target < len(agents):
        raise ValueError(f"target index {target} out of range for {len(agents)} agents")
    steps = dataset_spec(dataset).history_steps if history_steps is None else history_steps
    if steps < 1:
        raise ValueError(f"history_steps must be positive, got {steps}")
    horizon, n = HORIZON_STEPS, len(agents)

    hist, hist_mask = _gather([a.states for a in agents], [a.present for a in agents], steps, "states", True)
    absent = np.flatnonzero(~hist_mask[:, -1])
    if len(absent):
        i = int(absent[0])
        raise ValueError(f"agent {i} (track {agents[i].track_id}) is not present at the prediction time")
    fut, fut_mask = _gather(
        [a.future for a in agents], [a.future_present for a in agents], horizon, "future", False
    )

    origin = (float(hist[target, -1, 0]), float(hist[target, -1, 1]))
    flip, rotation = road.scene_turn(origin, context)
    scene_frame = SceneFrame(origin=origin, flip=flip, rotation=rotation)

    x = np.zeros((n, steps, FEATURE_DIM))
    x[..., :_K] = _to_scene_kinematics(hist, scene_frame)
    x[..., _K:] = road.features(hist[..., 0:2], context) + 0.0
    x[~hist_mask] = 0.0
    y = _to_scene_kinematics(fut, scene_frame)
    y[~fut_mask] = 0.0

    is_target = torch.zeros(n, dtype=torch.bool)
    is_target[target] = True
    data = Data(
        x=torch.from_numpy(x).float(),
        hist_mask=torch.from_numpy(hist_mask),
        y=torch.from_numpy(y).float(),
        fut_mask=torch.from_numpy(fut_mask),
        is_target=is_target,
        length=torch.tensor([float(a.length) for a in agents], dtype=torch.float32),
        width=torch.tensor([float(a.width) for a in agents], dtype=torch.float32),
        agent_class=torch.tensor([class_index(a.agent_class) for a in agents], dtype=torch.int64),
        track_id=torch.tensor([int(a.track_id) for a in agents], dtype=torch.int64),
        origin=torch.tensor([origin], dtype=torch.float64),
        flip=torch.tensor([scene_frame.flip], dtype=torch.bool),
        recording_id=torch.tensor([recording_id], dtype=torch.int64),
        frame=torch.tensor([frame], dtype=torch.int64),
    )
    return data, scene_frame
