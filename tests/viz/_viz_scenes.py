"""Scene files and fake predictions for the viewer tests."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np

from mtpgo.scene import DT, HORIZON_STEPS
from mtpgo.service.routes.viewer import EXAMPLES_DIR

EXAMPLES = sorted(p.stem for p in EXAMPLES_DIR.glob("*.json"))


def load_example(name: str) -> dict[str, Any]:
    """A bundled example scene file."""
    doc: dict[str, Any] = json.loads((EXAMPLES_DIR / f"{name}.json").read_text())
    return doc


def fake_prediction(
    doc: dict[str, Any],
    components: int = 3,
    model: str = "round/2xi-heun",
    seed: int = 0,
    covariances: bool = True,
) -> dict[str, Any]:
    """A ``/predict`` response for scene 0 of ``doc``: constant-velocity means with random offsets.

    Component weights are random and sorted decreasing, covariances grow with the step.
    """
    rng = np.random.default_rng(seed)
    scene = doc["scenes"][0]
    t0 = max(a["history"][-1]["t"] for a in scene["agents"])
    agents = []
    for agent in scene["agents"]:
        last, prev = agent["history"][-1], agent["history"][max(0, len(agent["history"]) - 2)]
        v = (
            (np.array([last["x"] - prev["x"], last["y"] - prev["y"]]) / DT)
            if len(agent["history"]) > 1
            else np.zeros(2)
        )
        weights = np.sort(rng.dirichlet(np.ones(components)))[::-1]
        comps = []
        for w in weights:
            drift = rng.normal(0.0, 0.3, size=2)
            k = np.arange(1, HORIZON_STEPS + 1)[:, None]
            means = np.array([last["x"], last["y"]]) + (v + drift) * DT * k
            comp: dict[str, Any] = {"weight": float(w), "means": means.tolist()}
            if covariances:
                comp["covariances"] = [
                    [[0.05 * i, 0.01 * i], [0.01 * i, 0.02 * i]] for i in range(1, HORIZON_STEPS + 1)
                ]
            comps.append(comp)
        agents.append({"id": agent["id"], "components": comps})
    timing = {
        "queue_ms": 0.5,
        "inference_ms": 3.0,
        "total_ms": 4.0,
        "batch_size": len(agents),
        "batch_scenes": 1,
    }
    entry = {
        "id": scene.get("id"),
        "model": model,
        "backend": "torch",
        "t0": t0,
        "timestamps": [round(t0 + DT * (k + 1), 6) for k in range(HORIZON_STEPS)],
        "agents": agents,
        "timing": timing,
    }
    return {"scenes": [entry], "timing": timing}


def without_background(doc: dict[str, Any]) -> dict[str, Any]:
    """A copy of ``doc`` whose scenes have no background image (the road is drawn)."""
    out = copy.deepcopy(doc)
    for scene in out["scenes"]:
        scene.get("viewer", {}).pop("background", None)
    return out


def example_path(name: str) -> Path:
    """Path of a bundled example."""
    return EXAMPLES_DIR / f"{name}.json"
