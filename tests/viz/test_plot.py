"""The static scene plot: one artist per agent, component and ellipse, opacity by weight, road drawing."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _viz_scenes import EXAMPLES, fake_prediction, load_example, without_background
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from mtpgo.service.routes.viewer import EXAMPLES_DIR
from mtpgo.viz.plot import DEFAULT_ELLIPSE_STEPS, _ellipse, plot_scene, save_figure


def _gids(ax: Axes) -> Counter[str]:
    """Counts of artist kinds (the gid up to its first ':' after the kind) in one panel."""
    kinds: Counter[str] = Counter()
    for artist in ax.get_children():
        gid = artist.get_gid()
        if gid:
            kinds[gid.split(":")[0] if not gid.startswith("road:") else ":".join(gid.split(":")[:2])] += 1
    return kinds


def _artists(ax: Axes, prefix: str) -> list[Any]:
    return [a for a in ax.get_children() if (a.get_gid() or "").startswith(prefix)]


@pytest.mark.parametrize("name", EXAMPLES)
@pytest.mark.parametrize("components", [1, 3])
def test_one_line_per_component_and_agent_and_ellipses_per_step(name: str, components: int) -> None:
    doc = load_example(name)
    models = [
        fake_prediction(doc, components, model=m, seed=i) for i, m in enumerate(("a/x-heun", "b/y-rk4"))
    ]
    fig = plot_scene(doc, models, base_dir=EXAMPLES_DIR)
    n = len(doc["scenes"][0]["agents"])
    assert isinstance(fig, Figure) and len(fig.axes) == 2
    for ax, model in zip(fig.axes, ("a/x-heun", "b/y-rk4"), strict=True):
        kinds = _gids(ax)
        assert kinds["history"] == n and kinds["box"] == n and kinds["truth"] == n
        assert kinds["mean"] == n * components
        assert kinds["cov"] == n * components * len(DEFAULT_ELLIPSE_STEPS)
        assert kinds["road:background"] == 1
        assert model in ax.get_title() and "ADE" in ax.get_title()


def test_horizon_cuts_paths_and_ellipses() -> None:
    doc = load_example(EXAMPLES[0])
    fig = plot_scene(doc, fake_prediction(doc, 2), horizon=2.0)  # 10 steps: ellipses at steps 4 and 9 only
    ax = fig.axes[0]
    assert _gids(ax)["cov"] == len(doc["scenes"][0]["agents"]) * 2 * 2
    for line in _artists(ax, "mean:"):
        assert len(line.get_xydata()) == 10
    with pytest.raises(ValueError, match="horizon"):
        plot_scene(doc, None, horizon=6.0)


def test_no_covariances_no_ellipses_and_scene_alone() -> None:
    doc = load_example(EXAMPLES[0])
    fig = plot_scene(doc, fake_prediction(doc, 2, covariances=False))
    assert _gids(fig.axes[0])["cov"] == 0 and _gids(fig.axes[0])["mean"] > 0
    alone = plot_scene(doc)
    assert len(alone.axes) == 1 and _gids(alone.axes[0])["mean"] == 0


def test_opacity_follows_weight() -> None:
    doc = load_example(EXAMPLES[0])
    response = fake_prediction(doc, 4)
    fig = plot_scene(doc, response)
    agent = response["scenes"][0]["agents"][0]
    weights = [c["weight"] for c in agent["components"]]
    lines = {a.get_gid(): a for a in _artists(fig.axes[0], f"mean:{agent['id']}:")}
    alphas = [lines[f"mean:{agent['id']}:{j}"].get_alpha() for j in range(len(weights))]
    assert alphas[0] == pytest.approx(1.0)  # the largest weight is opaque
    assert np.all(np.diff(alphas) <= 0) and alphas[-1] < alphas[0]
    ratio = (np.array(alphas) - 0.15) / 0.85
    assert ratio == pytest.approx(np.array(weights) / max(weights))


def test_only_selected_agents_are_predicted() -> None:
    doc = load_example(EXAMPLES[0])
    first = doc["scenes"][0]["agents"][0]["id"]
    fig = plot_scene(doc, fake_prediction(doc, 2), agents=[first])
    assert {a.get_gid().split(":")[1] for a in _artists(fig.axes[0], "mean:")} == {str(first)}


@pytest.mark.parametrize(
    ("cov", "width", "height", "angle"),
    [([[4.0, 0.0], [0.0, 1.0]], 4.0, 2.0, 0.0), ([[1.0, 0.0], [0.0, 9.0]], 6.0, 2.0, 90.0),
     ([[2.5, 1.5], [1.5, 2.5]], 4.0, 2.0, 45.0)],
)  # fmt: skip
def test_ellipse_axes_are_n_std_sqrt_eigenvalues(
    cov: list[list[float]], width: float, height: float, angle: float
) -> None:
    e = _ellipse((1.0, 2.0), np.array(cov), 1.0)
    assert (e.width, e.height) == (pytest.approx(width), pytest.approx(height))
    assert math.isclose(e.angle % 180.0, angle % 180.0, abs_tol=1e-6)
    assert e.center == (1.0, 2.0)


@pytest.mark.parametrize("name", EXAMPLES)
def test_drawn_road_without_background(name: str) -> None:
    doc = without_background(load_example(name))
    kinds = _gids(plot_scene(doc).axes[0])
    road = doc["scenes"][0]["road"]
    assert kinds["road:background"] == 0
    if road["type"] == "highway":
        assert kinds["road:marking"] == len(road["lane_markings"])
    else:
        assert kinds["road:ring"] == 2  # the ring's outer edge and the island


def test_y_down_frames_invert_the_axis() -> None:
    doc = without_background(load_example(EXAMPLES[0]))
    doc["scenes"][0]["y_axis"] = "down"
    ax = plot_scene(doc).axes[0]
    lo, hi = ax.get_ylim()
    assert lo > hi


def test_save_figure_writes_png(tmp_path: Path) -> None:
    doc = load_example(EXAMPLES[0])
    out = save_figure(
        plot_scene(doc, fake_prediction(doc), base_dir=EXAMPLES_DIR), tmp_path / "sub" / "f.png", dpi=60
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
