"""Scene files: splitting off the viewer extras, the drawable view, ADE/FDE against ground truth."""

from __future__ import annotations

import copy
import json
from typing import Any

import numpy as np
import pytest
from _viz_scenes import EXAMPLES, fake_prediction, load_example

from mtpgo.service.schemas import PredictRequest
from mtpgo.viz.scenefile import VIEWER_KEY, ade_fde, scene_metrics, scene_view, split_request


@pytest.mark.parametrize("name", EXAMPLES)
def test_split_strips_every_viewer_key_and_leaves_a_valid_request(name: str) -> None:
    doc = load_example(name)
    before = json.dumps(doc, sort_keys=True)
    body, extras = split_request(doc)
    assert json.dumps(doc, sort_keys=True) == before  # the input is not modified
    assert VIEWER_KEY not in json.dumps(body)
    assert len(extras) == len(body["scenes"]) and extras[0]["ground_truth"]
    PredictRequest.model_validate(body)
    with pytest.raises(ValueError, match="viewer"):  # the service rejects the extras: they must go
        PredictRequest.model_validate(doc)


def test_single_scene_object_is_wrapped() -> None:
    scene = copy.deepcopy(load_example(EXAMPLES[0])["scenes"][0])
    body, extras = split_request(scene)
    assert list(body) == ["scenes"] and len(body["scenes"]) == 1
    assert VIEWER_KEY not in body["scenes"][0] and extras[0] == scene[VIEWER_KEY]


@pytest.mark.parametrize(
    ("doc", "match"),
    [
        ({"model": "x"}, "'scenes' or 'agents'"),
        ({"scenes": []}, "non-empty"),
        ({"scenes": [3]}, r"scenes\[0\]"),
    ],
)
def test_malformed_files_are_rejected(doc: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        split_request(doc)


@pytest.mark.parametrize("name", EXAMPLES)
def test_view_reads_agents_ground_truth_and_road(name: str) -> None:
    doc = load_example(name)
    view = scene_view(doc)
    scene = doc["scenes"][0]
    assert len(view.agents) == len(scene["agents"])
    assert view.target == str(scene["target"]) and view.road_type == scene["road"]["type"]
    assert view.has_ground_truth and view.background is not None
    assert view.t0 == pytest.approx(max(a["history"][-1]["t"] for a in scene["agents"]))
    for agent in view.agents:
        assert agent.future_t is not None and agent.future_xy is not None
        assert np.all(agent.future_t > view.t0) and agent.future_xy.shape == (agent.future_t.size, 2)
    with pytest.raises(ValueError, match="out of range"):
        scene_view(doc, index=1)


def _shifted(doc: dict[str, Any], offset: tuple[float, float]) -> dict[str, Any]:
    """A prediction whose largest-weight component is the ground truth plus ``offset``."""
    response = fake_prediction(doc, components=2)
    truths = {g["id"]: g["future"] for g in doc["scenes"][0]["viewer"]["ground_truth"]}
    entry = response["scenes"][0]
    for agent in entry["agents"]:
        best = max(agent["components"], key=lambda c: c["weight"])
        by_t = {round(r[0], 6): r[1:] for r in truths[agent["id"]]}
        best["means"] = [
            [by_t[round(t, 6)][0] + offset[0], by_t[round(t, 6)][1] + offset[1]] if round(t, 6) in by_t else m
            for t, m in zip(entry["timestamps"], best["means"], strict=True)
        ]
    return entry


@pytest.mark.parametrize("name", EXAMPLES)
def test_ade_fde_use_the_largest_weight_component(name: str) -> None:
    doc = load_example(name)
    view = scene_view(doc)
    entry = _shifted(doc, (3.0, 4.0))
    for agent, track in zip(entry["agents"], view.agents, strict=True):
        ade, fde = ade_fde(agent, entry["timestamps"], track)
        assert ade == pytest.approx(5.0)
        full = track.future_t is not None and np.isclose(track.future_t[-1], entry["timestamps"][-1])
        assert (fde == pytest.approx(5.0)) if full else fde is None
    m = scene_metrics(view, entry)
    assert m["ade"] == pytest.approx(5.0) and m["target_ade"] == pytest.approx(5.0)
    assert m["agents"] == len(view.agents)


def test_partial_future_has_ade_but_no_fde() -> None:
    doc = load_example(EXAMPLES[0])
    scene = doc["scenes"][0]
    truth = scene["viewer"]["ground_truth"][0]
    truth["future"] = truth["future"][:10]  # the agent leaves after 2 s
    view = scene_view(doc)
    entry = _shifted(doc, (0.0, 2.0))
    ade, fde = ade_fde(entry["agents"][0], entry["timestamps"], view.agents[0])
    assert ade == pytest.approx(2.0) and fde is None


def test_ground_truth_at_other_times_matches_nothing() -> None:
    doc = load_example(EXAMPLES[0])
    view = scene_view(doc)
    entry = fake_prediction(doc)["scenes"][0]
    entry["timestamps"] = [t + 0.1 for t in entry["timestamps"]]  # between the ground truth's stamps
    assert ade_fde(entry["agents"][0], entry["timestamps"], view.agents[0]) == (None, None)
    assert scene_metrics(view, entry)["ade"] is None
