"""The rounD error-by-phase breakdown of the results report."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from mtpgo.data.cache import load_split
from mtpgo.models.config import ModelConfig
from mtpgo.training.evaluate import baseline_model, evaluate_model
from mtpgo.training.phases import PHASES, classify_phases, phase_ade

EDGE = 25.0


def test_phases_of_hand_made_paths() -> None:
    h = 5
    paths = {
        "approach": (40.0, torch.linspace(38.0, 30.0, h)),
        "waiting": (30.0, torch.full((h,), 30.2)),  # standing at the yield line
        "departure": (30.0, torch.linspace(32.0, 45.0, h)),
        "enters ring": (35.0, torch.linspace(30.0, 20.0, h)),
        "on ring": (20.0, torch.full((h,), 20.0)),
        "leaves ring": (20.0, torch.linspace(21.0, 35.0, h)),
        "unseen": (20.0, torch.zeros(h)),
    }
    r0 = torch.tensor([v[0] for v in paths.values()])
    r = torch.stack([v[1] for v in paths.values()])
    mask = torch.ones_like(r, dtype=torch.bool)
    mask[-1] = False
    mask[4, -1] = False  # the last observed step decides: "on ring" is still on it at step 3 ...
    r[4, -1] = 60.0  # ... whatever the unobserved last step holds
    got = classify_phases(r0, r, mask, EDGE).tolist()
    want = [PHASES.index(p) for p in ("approach", "approach", "departure", "enters ring", "on ring")]
    assert got == [*want, PHASES.index("leaves ring"), -1]


def test_contributions_add_up_to_the_overall_ade(tiny_cache: Path) -> None:
    data = load_split(tiny_cache, "round", "test")
    model = baseline_model(ModelConfig(dataset="round", motion="ca"), (1.0, 1.0))
    phases = phase_ade(model, data, EDGE)
    assert set(phases) == set(PHASES)
    overall = evaluate_model(model, data)["all"]
    assert sum(p["agents"] for p in phases.values()) == overall["agents"]
    assert sum(p["contribution"] for p in phases.values()) == pytest.approx(overall["ade"], rel=1e-6)
    assert sum(p["share"] for p in phases.values()) == pytest.approx(1.0)
    assert sum(p["agents"] > 0 for p in phases.values()) >= 3  # a roundabout has more than one phase
