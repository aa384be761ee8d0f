"""The highD error-by-manoeuvre breakdown of the results report."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from mtpgo.data.cache import load_split
from mtpgo.models.config import ModelConfig
from mtpgo.training.evaluate import baseline_model, evaluate_model
from mtpgo.training.manoeuvres import MANOEUVRES, classify_manoeuvres, manoeuvre_ade, manoeuvre_section


def test_manoeuvres_of_hand_made_paths() -> None:
    h = 5
    flat = torch.zeros(h)
    paths = {  # speed, lateral displacement over the horizon; t0 speed 20 m/s
        "cruises": (torch.full((h,), 21.5), torch.full((h,), 1.5)),  # inside both bands
        "slows down": (torch.linspace(20.0, 15.0, h), flat),
        "slows, then faster": (torch.tensor([20.0, 17.0, 20.0, 23.0, 25.0]), flat),  # the dip decides
        "speeds up": (torch.linspace(20.0, 26.0, h), flat),
        "changes lane": (torch.linspace(20.0, 12.0, h), torch.linspace(0.0, -3.5, h)),  # over the rest
        "unseen": (flat, flat),
    }
    speed = torch.stack([v[0] for v in paths.values()])
    lateral = torch.stack([v[1] for v in paths.values()])
    mask = torch.ones_like(speed, dtype=torch.bool)
    mask[-1] = False
    mask[0, -1] = False  # only observed steps count: ...
    speed[0, -1], lateral[0, -1] = 40.0, 9.0  # ... whatever the unobserved last step holds
    got = classify_manoeuvres(torch.full((len(paths),), 20.0), speed, lateral, mask).tolist()
    want = ["cruises", "slows down", "slows down", "speeds up", "changes lane"]
    assert got == [*(MANOEUVRES.index(m) for m in want), -1]


def test_contributions_add_up_to_the_overall_ade(tiny_cache: Path) -> None:
    # the bookkeeping does not depend on the road: the tiny cache is a roundabout's
    data = load_split(tiny_cache, "round", "test")
    model = baseline_model(ModelConfig(dataset="round", motion="ca"), (1.0, 1.0))
    classes = manoeuvre_ade(model, data)
    assert set(classes) == set(MANOEUVRES)
    overall = evaluate_model(model, data)["all"]
    assert sum(c["agents"] for c in classes.values()) == overall["agents"]
    assert sum(c["contribution"] for c in classes.values()) == pytest.approx(overall["ade"], rel=1e-6)
    assert sum(c["share"] for c in classes.values()) == pytest.approx(1.0)
    for c in classes.values():  # the closest component is never farther than the top-weight one
        assert c["agents"] == 0 or c["best_component"] <= c["ade"] * (1 + 1e-6)  # float32 top ADE


def test_section_says_why_it_is_missing(tmp_path: Path) -> None:
    assert "no corpus given" in "\n".join(manoeuvre_section({}, tmp_path, None))
    assert "lacks highD baselines" in "\n".join(manoeuvre_section({}, tmp_path, tmp_path))
