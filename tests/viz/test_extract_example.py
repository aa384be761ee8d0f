"""Example extraction from SUMO recordings, and the bundled example files.

A short synthetic recording per road type is generated with the project's SUMO generator; the extracted
example must be a valid ``/predict`` body whose scene, prepared by the service, has the same features as
the scene preprocessing builds from the recording, and whose ground truth is the recording's future.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from _viz_scenes import EXAMPLES, load_example
from PIL import Image

from mtpgo.data.preprocess import PreprocessConfig, downsample, recording_scenes
from mtpgo.data.readers import Recording, find_recordings, read_recording
from mtpgo.data.synth.generate import synthesize
from mtpgo.data.synth.scenarios import get_scenario
from mtpgo.scene import DT, HISTORY_STEPS, HORIZON_STEPS
from mtpgo.service.prepare import prepare_scene
from mtpgo.service.routes.viewer import EXAMPLES_DIR
from mtpgo.service.schemas import PredictRequest
from mtpgo.viz.extract_example import example_from_recording, write_example
from mtpgo.viz.scenefile import split_request

torch.set_num_threads(1)

SITES = {"highd": "highway", "round": "roundabout"}


@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One 24 s synthetic recording per dataset (SUMO, fixed seed)."""
    out = {}
    for dataset, scenario in SITES.items():
        folder = tmp_path_factory.mktemp(scenario)
        scn = dataclasses.replace(get_scenario(scenario), warmup=20.0)
        synthesize(scn, minutes=0.4, seed=3, out=folder, recordings=1, workers=1)
        out[dataset] = folder
    return out


def _recording(raw: Path, dataset: str) -> Recording:
    return read_recording(find_recordings(raw, dataset)[0], dataset)


@pytest.mark.parametrize("dataset", list(SITES))
def test_extracted_example_is_a_request_with_the_recordings_future(
    raw: dict[str, Path], dataset: str, tmp_path: Path
) -> None:
    out = tmp_path / "ex.json"
    doc = write_example(raw[dataset], dataset, out)
    assert json.loads(out.read_text()) == doc
    body, extras = split_request(doc)
    request = PredictRequest.model_validate(body)
    scene = request.scenes[0]
    assert scene.road.type == SITES[dataset] and scene.target == scene.agents[0].id
    assert 2 <= len(scene.agents) <= 6
    t0 = max(a.history[-1].t for a in scene.agents)
    for agent in scene.agents:  # full, uniform 0.2 s histories ending at t0
        t = np.array([s.t for s in agent.history])
        assert len(t) == HISTORY_STEPS[dataset] and np.allclose(np.diff(t), DT) and t[-1] == pytest.approx(t0)

    rec = _recording(raw[dataset], dataset)
    f0, factor, grid = downsample(rec)
    by_id = {g.track.track_id: g for g in grid}
    g0 = round(t0 * rec.frame_rate - f0) // factor
    truths = extras[0]["ground_truth"]
    assert [g["id"] for g in truths] == [a.id for a in scene.agents]
    for truth in truths:  # the recording's own positions at the next 25 grid steps
        fut, present = by_id[truth["id"]].window(g0 + 1, HORIZON_STEPS)
        rows = np.array(truth["future"])
        assert len(rows) == present.sum() and len(rows) >= 1
        assert np.allclose(rows[:, 0], t0 + DT * (1 + np.flatnonzero(present)), atol=1e-6)
        assert np.allclose(rows[:, 1:], fut[present, :2], atol=0.006)

    image = extras[0]["background"]
    x0, x1, y0, y1 = image["extent"]
    with Image.open(tmp_path / image["image"]) as png:
        assert png.width / png.height == pytest.approx((x1 - x0) / (y1 - y0), rel=0.05)
    xy = np.array([[s.x, s.y] for a in scene.agents for s in a.history])
    assert np.all((xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1))
    if dataset == "round":
        inner, outer = extras[0]["ring"]
        assert 0 < inner < outer


@pytest.mark.parametrize("dataset", list(SITES))
def test_service_builds_the_same_scene_as_preprocessing(raw: dict[str, Path], dataset: str) -> None:
    rec = _recording(raw[dataset], dataset)
    doc, _ = example_from_recording(rec)
    source = doc["scenes"][0]["viewer"]["source"]
    body, _ = split_request(doc)
    prepared = prepare_scene(
        PredictRequest.model_validate(body).scenes[0], 0, dataset, HISTORY_STEPS[dataset]
    )
    scenes = recording_scenes(rec, PreprocessConfig(dataset=dataset))
    [ref] = [
        s
        for s in scenes
        if int(s.frame) == source["frame"] and int(s.track_id[s.is_target][0]) == source["target_track"]
    ]
    order = [int(i) for i in ref.track_id]
    ids = [a["id"] for a in body["scenes"][0]["agents"]]
    x = prepared.data.x[[ids.index(i) for i in order]]
    # same features up to the example's rounding (2 decimals of m, m/s, m/s^2, rad)
    assert torch.allclose(x, ref.x, atol=0.02), (x - ref.x).abs().amax(dim=(0, 1))
    assert torch.equal(prepared.data.hist_mask[[ids.index(i) for i in order]], ref.hist_mask)


def test_explicit_pick_and_no_match(raw: dict[str, Path]) -> None:
    rec = _recording(raw["round"], "round")
    doc, _ = example_from_recording(rec)
    source = doc["scenes"][0]["viewer"]["source"]
    again, _ = example_from_recording(rec, frame=source["frame"], track=source["target_track"])
    assert again == doc
    with pytest.raises(ValueError, match="no scene with frame=-1"):
        example_from_recording(rec, frame=-1)
    with pytest.raises(ValueError, match="at most 1 agents"):
        example_from_recording(rec, max_agents=1)


@pytest.mark.parametrize("name", EXAMPLES)
def test_bundled_examples_are_small_valid_and_complete(name: str) -> None:
    path = EXAMPLES_DIR / f"{name}.json"
    assert path.stat().st_size < 16_000
    doc = load_example(name)
    body, extras = split_request(doc)
    PredictRequest.model_validate(body)
    assert extras[0]["ground_truth"] and extras[0]["source"]["synth"]["scenario"] == name
    assert extras[0]["source"]["split"] == "test"  # from the project's standard synthetic test sets
    assert (EXAMPLES_DIR / extras[0]["background"]["image"]).stat().st_size < 16_000


def test_bundled_examples_cover_both_road_types() -> None:
    assert {load_example(n)["scenes"][0]["road"]["type"] for n in EXAMPLES} == set(SITES.values())
