"""The scene viewer's library side: scene files, the static scene plot and the example scenes."""

from mtpgo.viz.plot import DEFAULT_ELLIPSE_STEPS, plot_scene, save_figure, scene_predictions
from mtpgo.viz.scenefile import (
    VIEWER_KEY,
    AgentTrack,
    Background,
    SceneView,
    ade_fde,
    agent_key,
    scene_metrics,
    scene_view,
    split_request,
)

__all__ = [
    "DEFAULT_ELLIPSE_STEPS",
    "VIEWER_KEY",
    "AgentTrack",
    "Background",
    "SceneView",
    "ade_fde",
    "agent_key",
    "plot_scene",
    "save_figure",
    "scene_metrics",
    "scene_predictions",
    "scene_view",
    "split_request",
]
