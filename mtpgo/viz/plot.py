r"""The static scene plot: road, histories, ground truth and each model's predicted mixture.

One panel per model (side by side, the same limits). Every component's mean path is drawn with opacity
proportional to its weight, :math:`\alpha_j = \alpha_{min} + (1 - \alpha_{min})\, \pi_j / \max_i \pi_i`,
and its position covariance :math:`\Sigma_k` at a few horizon steps as the ellipse
:math:`(x - \mu_k)^\top \Sigma_k^{-1} (x - \mu_k) = n^2` (``n_std`` standard deviations; semi-axes
:math:`n \sqrt{\lambda_{1,2}}` along the eigenvectors of :math:`\Sigma_k`).

Artists carry ``gid`` labels so that tests and notebooks can find them: ``history:<agent>``,
``box:<agent>``, ``truth:<agent>``, ``mean:<agent>:<component>``, ``cov:<agent>:<component>:<step>``,
``road:marking:<i>``, ``road:ring:<i>``, ``road:background``.
"""

from __future__ import annotations

import base64
import io
import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Ellipse, Polygon
from numpy.typing import NDArray
from PIL import Image

from mtpgo.scene import DT, HORIZON_STEPS
from mtpgo.viz.scenefile import AgentTrack, Background, SceneView, agent_key, scene_metrics, scene_view

__all__ = ["DEFAULT_ELLIPSE_STEPS", "plot_scene", "save_figure", "scene_predictions"]

log = logging.getLogger(__name__)

DEFAULT_ELLIPSE_STEPS: Final[tuple[int, ...]] = (4, 9, 14, 19, 24)  # 1 s ... 5 s (0-based steps)
MIN_ALPHA: Final[float] = 0.15
MARGIN: Final[float] = 8.0  # [m] around everything drawn
_COLOURS: Final[tuple[str, ...]] = (
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e",
    "#17becf", "#e377c2", "#8c564b", "#bcbd22", "#7f7f7f",
)  # fmt: skip


def scene_predictions(predictions: Any, scene_index: int = 0) -> list[Mapping[str, Any]]:
    """Normalise ``predictions`` to one ``/predict`` scene entry per model.

    Accepts ``None``, one ``/predict`` response (``{"scenes": [...]}``), one scene entry (with
    ``agents`` and ``model``), or a sequence of either (one per model).
    """
    if predictions is None:
        return []
    items = [predictions] if isinstance(predictions, Mapping) else list(predictions)
    out = []
    for i, item in enumerate(items):
        if "scenes" in item:
            scenes = item["scenes"]
            if not 0 <= scene_index < len(scenes):
                raise ValueError(f"predictions[{i}] has {len(scenes)} scenes, asked for scene {scene_index}")
            out.append(scenes[scene_index])
        elif "agents" in item:
            out.append(item)
        else:
            raise ValueError(f"predictions[{i}] is neither a /predict response nor a scene entry")
    return out


def _load_image(spec: Background, base_dir: Path | None) -> NDArray[Any]:
    if spec.image.startswith("data:"):
        _, payload = spec.image.split(",", 1)
        source: Any = io.BytesIO(base64.b64decode(payload))
    else:
        path = Path(spec.image)
        source = path if path.is_absolute() or base_dir is None else base_dir / path
    with Image.open(source) as image:
        return np.asarray(image.convert("RGB"))


def _draw_road(ax: Axes, view: SceneView, base_dir: Path | None, xlim: tuple[float, float]) -> None:
    if view.background is not None:
        try:
            image = _load_image(view.background, base_dir)
        except (OSError, ValueError) as exc:  # missing or unreadable: draw the road instead
            log.warning("background image %s not drawn (%s); drawing the road", view.background.image, exc)
        else:
            x0, x1, y0, y1 = view.background.extent
            top, bottom = (y1, y0) if view.y_axis == "up" else (y0, y1)  # the image's first row is at the top
            ax.imshow(
                image,
                extent=(x0, x1, bottom, top),
                origin="upper",
                zorder=0,
                gid="road:background",
                interpolation="bilinear",
            )
            return  # the image shows the road; drawn geometry would hide it
    if view.road_type == "highway":
        marks = sorted(float(v) for v in view.road["lane_markings"])
        for i, y in enumerate(marks):
            edge = i in (0, len(marks) - 1)
            line = Line2D(
                xlim, (y, y), color="0.35", lw=1.4 if edge else 0.9, ls="-" if edge else (0, (6, 6))
            )
            line.set_gid(f"road:marking:{i}")
            line.set_zorder(1)
            ax.add_line(line)
    else:
        cx, cy = (float(v) for v in view.road["centre"])
        if view.ring is not None:  # the ring's asphalt, then the central island on top of it
            for i, (r, fc) in enumerate(zip(view.ring[::-1], ("0.9", "#d5e5c8"), strict=True)):
                circle = Circle((cx, cy), r, fc=fc, ec="0.35", lw=1.2, zorder=1 + 0.1 * i)
                circle.set_gid(f"road:ring:{i}")
                ax.add_patch(circle)
        ax.plot([cx], [cy], marker="+", color="0.35", ms=10, zorder=1, gid="road:centre")


def _box(track: AgentTrack) -> NDArray[np.float64]:
    c, s = math.cos(track.heading), math.sin(track.heading)
    half = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], dtype=np.float64) * [
        track.length / 2,
        track.width / 2,
    ]
    rot = np.array([[c, -s], [s, c]])
    return np.asarray(track.xy[-1] + half @ rot.T)


def _draw_agents(ax: Axes, view: SceneView, colours: Mapping[str, str]) -> None:
    for track in view.agents:
        key = agent_key(track.id)
        colour = colours[key]
        is_target = key == view.target
        (line,) = ax.plot(*track.xy.T, color=colour, lw=2.2 if is_target else 1.6, zorder=4)
        line.set_gid(f"history:{key}")
        box = Polygon(
            _box(track), closed=True, fc=colour, ec="black" if is_target else "white", lw=0.8, zorder=5
        )
        box.set_gid(f"box:{key}")
        ax.add_patch(box)
        if track.future_xy is not None and track.future_xy.size:
            (truth,) = ax.plot(*track.future_xy.T, color="black", lw=1.1, ls="--", zorder=6)
            truth.set_gid(f"truth:{key}")


def _ellipse(mean: Sequence[float], cov: NDArray[np.float64], n_std: float, **kwargs: Any) -> Ellipse:
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    vals = np.clip(vals, 0.0, None)
    angle = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))  # major axis: eigenvector of the larger value
    return Ellipse(
        (float(mean[0]), float(mean[1])),
        width=2 * n_std * math.sqrt(vals[1]),
        height=2 * n_std * math.sqrt(vals[0]),
        angle=angle,
        **kwargs,
    )


def _draw_prediction(
    ax: Axes,
    prediction: Mapping[str, Any],
    colours: Mapping[str, str],
    steps: int,
    ellipse_steps: Sequence[int],
    n_std: float,
    agents: set[str] | None,
) -> NDArray[np.float64]:
    """Draw one model's mixture; returns every drawn mean point, (n, 2)."""
    points = [np.zeros((0, 2))]
    for agent in prediction["agents"]:
        key = agent_key(agent["id"])
        if agents is not None and key not in agents:
            continue
        colour = colours.get(key, "0.3")
        top = max(float(c["weight"]) for c in agent["components"]) or 1.0
        for j, comp in enumerate(agent["components"]):
            alpha = MIN_ALPHA + (1.0 - MIN_ALPHA) * float(comp["weight"]) / top
            means = np.asarray(comp["means"], dtype=np.float64).reshape(-1, 2)[:steps]
            (line,) = ax.plot(*means.T, color=colour, alpha=alpha, lw=1.4, zorder=3)
            line.set_gid(f"mean:{key}:{j}")
            points.append(means)
            if comp.get("covariances") is None:
                continue
            covs = np.asarray(comp["covariances"], dtype=np.float64).reshape(-1, 2, 2)
            for k in ellipse_steps:
                if k >= min(steps, len(covs)):
                    continue
                patch = _ellipse(means[k], covs[k], n_std, fc=colour, ec=colour, alpha=0.3 * alpha, lw=0.6)
                patch.set_gid(f"cov:{key}:{j}:{k}")
                patch.set_zorder(2)
                ax.add_patch(patch)
    return np.concatenate(points)


def _limits(view: SceneView, extra: NDArray[np.float64]) -> tuple[tuple[float, float], tuple[float, float]]:
    parts = [extra] + [a.xy for a in view.agents]
    parts += [a.future_xy for a in view.agents if a.future_xy is not None]
    if view.road_type == "roundabout":
        cx, cy = (float(v) for v in view.road["centre"])
        r = view.ring[1] if view.ring is not None else 0.0
        parts.append(np.array([[cx - r, cy - r], [cx + r, cy + r]]))
    pts = np.concatenate([p.reshape(-1, 2) for p in parts])
    lo, hi = pts.min(axis=0) - MARGIN, pts.max(axis=0) + MARGIN
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def _title(prediction: Mapping[str, Any] | None, view: SceneView) -> str:
    if prediction is None:
        return view.id or "scene"
    head = f"{prediction.get('model', '?')} ({prediction.get('backend', '?')})"
    timing = prediction.get("timing") or {}
    if "inference_ms" in timing:
        head += f", inference {float(timing['inference_ms']):.1f} ms"
    if not view.has_ground_truth:
        return head
    m = scene_metrics(view, prediction)

    def fmt(v: float | None) -> str:
        return "n/a" if v is None else f"{v:.2f} m"

    return f"{head}\nADE {fmt(m['ade'])}, FDE {fmt(m['fde'])} (mean over {m['agents']} agents)"


def plot_scene(
    scene: Mapping[str, Any],
    predictions: Any = None,
    *,
    scene_index: int = 0,
    base_dir: str | Path | None = None,
    horizon: float = HORIZON_STEPS * DT,
    ellipse_steps: Sequence[int] = DEFAULT_ELLIPSE_STEPS,
    n_std: float = 2.0,
    agents: Sequence[int | str] | None = None,
    panel_size: tuple[float, float | None] = (6.0, None),
) -> Figure:
    """Plot a scene with the predictions of one or more models, one panel per model.

    Args:
        scene: a scene file (``/predict`` body, optionally with ``viewer`` extras: ground truth,
            background image, roundabout radii; see :mod:`mtpgo.viz.scenefile`).
        predictions: ``None`` (scene only), a ``/predict`` response or scene entry, or a sequence of
            them (one per model, drawn side by side).
        scene_index: which scene of a multi-scene file (and of each response).
        base_dir: folder that relative background image names are resolved against (an image that
            cannot be read is logged and the road is drawn instead).
        horizon: draw predictions up to this many seconds after t0 (0 < horizon <= 5).
        ellipse_steps: 0-based future steps with covariance ellipses (step k is t0 + (k + 1) 0.2 s).
        n_std: ellipse size in standard deviations.
        agents: ids of the agents whose predictions are drawn (default: all).
        panel_size: (width, height) of one panel [inch]; height ``None`` follows the scene's aspect.

    Returns:
        The figure (matplotlib ``Figure``, not attached to pyplot; save with :func:`save_figure`).
    """
    if not 0.0 < horizon <= HORIZON_STEPS * DT + 1e-9:
        raise ValueError(f"horizon must be in (0, {HORIZON_STEPS * DT}] s, got {horizon}")
    if n_std <= 0:
        raise ValueError(f"n_std must be positive, got {n_std}")
    view = scene_view(scene, scene_index)
    entries = scene_predictions(predictions, scene_index)
    steps = round(horizon / DT)
    colours = {agent_key(a.id): _COLOURS[i % len(_COLOURS)] for i, a in enumerate(view.agents)}
    wanted = {agent_key(a) for a in agents} if agents is not None else None
    panels = max(1, len(entries))
    width = panel_size[0]
    fig = Figure(figsize=(width * panels, panel_size[1] or width), layout="constrained")
    axes = fig.subplots(1, panels, squeeze=False)[0]
    drawn = []
    shown: list[Mapping[str, Any] | None] = list(entries) or [None]
    for ax, entry in zip(axes, shown, strict=True):
        _draw_agents(ax, view, colours)
        if entry is not None:
            drawn.append(_draw_prediction(ax, entry, colours, steps, ellipse_steps, n_std, wanted))
        ax.set_title(_title(entry, view), fontsize=9)
    xlim, ylim = _limits(view, np.concatenate(drawn) if drawn else np.zeros((0, 2)))
    base = Path(base_dir) if base_dir is not None else None
    for ax in axes:
        _draw_road(ax, view, base, xlim)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlim(*xlim)
        ax.set_ylim(*(ylim if view.y_axis == "up" else ylim[::-1]))
        ax.set_xlabel("x [m]")
        ax.grid(True, lw=0.3, alpha=0.5)
    axes[0].set_ylabel("y [m]")
    if panel_size[1] is None:  # plot area at the data's aspect, plus room for title and labels
        aspect = (ylim[1] - ylim[0]) / (xlim[1] - xlim[0])
        fig.set_size_inches(width * panels, min(max(width * aspect + 1.2, 2.0), 1.5 * width))
    return fig


def save_figure(fig: Figure, path: str | Path, dpi: int = 150) -> Path:
    """Write ``fig`` to ``path`` (format from the suffix, e.g. ``.png``); parent folders are created."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(target, dpi=dpi)
    return target
