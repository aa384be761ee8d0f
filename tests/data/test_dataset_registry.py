"""A new data set is one registry row, a reader subclass and a road class: a test-only one runs end to end.

``fakeround`` is a rounD-family data set (``xCenter``, ``yCenter``, ``heading``, ``trackId``) whose files
store the heading in radians instead of degrees, with a history of 12 steps, a 40 m neighbour radius and
only the ``centre`` road context. Registering it (temporarily, with ``monkeypatch``) is all it takes for
``prepare``, training, the store and ``/predict`` to know it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pandas as pd
import pytest
import torch
from _data_recordings import circling_round, write_round
from _store import assert_served_means_are_the_models, wait_loaded
from fastapi.testclient import TestClient
from numpy.typing import NDArray

from mtpgo.data.cache import load_split, prepare
from mtpgo.data.features import Road, RoundaboutRoad
from mtpgo.data.preprocess import NEIGHBOUR_RADIUS, PreprocessConfig
from mtpgo.data.readers import READERS, RounDReader, find_recordings, read_recording
from mtpgo.datasets import DATASET_SPECS, DatasetSpec, dataset_spec
from mtpgo.models.build import load_checkpoint
from mtpgo.models.config import ModelConfig
from mtpgo.scene import DATASETS, HISTORY_STEPS
from mtpgo.service.app import create_app
from mtpgo.service.prepare import prepare_scene
from mtpgo.service.schemas import SceneInput
from mtpgo.service.settings import Settings
from mtpgo.service.wire_examples import EXAMPLE_REQUEST
from mtpgo.training.config import TrainConfig
from mtpgo.training.store import write_entry
from mtpgo.training.trainer import train

NAME = "fakeround"
STEPS = 12
CENTRE = (40.0, -30.0)


class FakeRoundabout(RoundaboutRoad):
    """The fake data set's road: a roundabout described by its centre only (no ring context)."""

    contexts: ClassVar[tuple[str, ...]] = ("centre",)


class FakeReader(RounDReader):
    """The rounD layout with the heading in radians."""

    uses_locations: ClassVar[bool] = False

    def states(self, df: pd.DataFrame, direction: NDArray[np.int64]) -> NDArray[np.float64]:
        return super().states(df.assign(heading=np.degrees(df["heading"].to_numpy())), direction)

    def roads(self, *args: Any, **kwargs: Any) -> dict[int, Road]:
        road = super().roads(*args, **kwargs)[0]
        assert isinstance(road, RoundaboutRoad)
        return {0: FakeRoundabout(road.centre)}


SPEC = DatasetSpec(
    name=NAME,
    title="fakeD",
    road=FakeRoundabout,
    reader=NAME,
    history_steps=STEPS,
    contexts=("centre",),
    feature_scale={"centre": (20.0, 20.0, 10.0, 10.0, 2.0, 2.0, 1.0, 20.0, 1.0)},
    neighbour_radius=40.0,
    columns=DATASET_SPECS["round"].columns,
    track_id="trackId",
    recording_id="recordingId",
    background=("_background.png",),
    corpus_context="centre",
    max_extent=80.0,
)


@pytest.fixture
def fake_dataset(monkeypatch: pytest.MonkeyPatch) -> DatasetSpec:
    """``fakeround`` registered for one test (row and reader removed afterwards)."""
    monkeypatch.setitem(DATASET_SPECS, NAME, SPEC)
    monkeypatch.setitem(READERS, NAME, FakeReader)
    return SPEC


def _write_recordings(raw: Path) -> None:
    """Three 14 s recordings of five cars circling the centre, heading written in radians."""
    for rec in range(1, 4):
        cars = [
            circling_round(i, 0, 350, CENTRE, 18.0 + (i % 2) * 3.0, 6.0 + 0.3 * i + 0.2 * rec, phase=1.2 * i)
            for i in range(5)
        ]
        write_round(raw, rec, cars)
        tracks = raw / f"{rec:02d}_tracks.csv"
        df = pd.read_csv(tracks)
        df["heading"] = np.radians(df["heading"])
        df.to_csv(tracks, index=False)


@pytest.mark.usefixtures("fake_dataset")
def test_the_views_read_the_registry() -> None:
    assert NAME in DATASETS and HISTORY_STEPS[NAME] == STEPS and NEIGHBOUR_RADIUS[NAME] == 40.0
    from mtpgo.cli import build_parser

    args = build_parser(["data"]).parse_args(
        ["data", "prepare", "--dataset", NAME, "--raw", "r", "--out", "o"]
    )
    assert args.dataset == NAME
    with pytest.raises(ValueError, match="road context 'ring' does not fit 'fakeround'"):
        ModelConfig(dataset=NAME, context="ring")


def test_a_row_is_checked_against_its_road_class() -> None:
    with pytest.raises(ValueError, match="FakeRoundabout has no road context ring; valid: centre"):
        dataclasses.replace(SPEC, contexts=("centre", "ring"))
    with pytest.raises(ValueError, match="no feature_scale for centre"):
        dataclasses.replace(SPEC, feature_scale={})
    with pytest.raises(ValueError, match="unknown dataset 'fakeround'; valid: highd, round"):
        dataset_spec(NAME)  # not registered outside the fixture


@pytest.mark.usefixtures("fake_dataset")
def test_a_registered_dataset_prepares_trains_stores_and_serves(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    _write_recordings(tmp_path / "raw")
    recording = read_recording(find_recordings(tmp_path / "raw", NAME)[0], NAME)
    assert isinstance(recording.roads[0], FakeRoundabout)
    for track in recording.tracks:  # the reader took the heading as radians: it is the travel direction
        s = track.states
        np.testing.assert_allclose(np.cos(s[:, 6] - np.arctan2(s[:, 3], s[:, 2])), 1.0, atol=1e-9)

    prepare(tmp_path / "raw", tmp_path / "cache", PreprocessConfig(dataset=NAME, stride=5), workers=1)
    scene = load_split(tmp_path / "cache", NAME, "train")[0]
    assert scene.x.shape[1:] == (STEPS, 9)
    assert float(scene.x[:, -1, 7].min()) > 15.0  # r [m]: every car is on its circle about the centre

    model_config = ModelConfig(dataset=NAME, motion="2xi", hidden=8, components=2)
    result = train(
        TrainConfig(
            model=model_config,
            data=str(tmp_path / "cache"),
            out=str(tmp_path / "run"),
            epochs=1,
            max_steps=2,
            batch_size=4,
            val_scenes=4,
            threads=1,
        )
    )
    assert result.best is not None and result.summary["model_id"] == f"{NAME}/2xi-rk4"
    model, _ = load_checkpoint(result.best)
    assert model.config.num_history == STEPS

    store = tmp_path / "store"
    pt, _ = write_entry(store, model, {"metrics": {"ade": 1.0}, "training": {"data": "fakeround test"}})
    assert pt == store / NAME / "2xi-rk4.pt"

    scene_json = dict(EXAMPLE_REQUEST["scenes"][0]) | {"model": f"{NAME}/2xi-rk4"}
    settings = Settings(model_store=store, cache_dir=tmp_path / "onnx", backend="torch")
    with TestClient(create_app(settings)) as client:
        wait_loaded(client)
        (info,) = client.get("/models").json()["models"]
        assert (info["id"], info["dataset"], info["road"]) == (f"{NAME}/2xi-rk4", NAME, "roundabout")
        assert (info["history_steps"], info["road_context"]) == (STEPS, "centre")
        answer = client.post("/predict", json={"scenes": [scene_json], "options": {"decimals": 9}})
    assert answer.status_code == 200, answer.text
    (served,) = answer.json()["scenes"]
    assert served["model"] == f"{NAME}/2xi-rk4"

    # the same scene through the library: the served means are the model's, mapped back to the world
    prepared = prepare_scene(SceneInput.model_validate(scene_json), 0, NAME, STEPS, "centre")
    assert prepared.data.x.shape[1] == STEPS
    assert_served_means_are_the_models(served, model, prepared)
