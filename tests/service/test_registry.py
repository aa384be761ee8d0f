"""The automatic default model per road type."""

from __future__ import annotations

from typing import Any, cast

import pytest

from mtpgo.service.batcher import Batcher
from mtpgo.service.registry import DEFAULT_ADE_MARGIN, LoadedModel, ModelRegistry
from mtpgo.service.schemas import ModelInfo
from mtpgo.service.settings import Settings


def _model(model_id: str, ade: float, backend: str, tested_on: str = "own sites") -> LoadedModel:
    dataset, name = model_id.split("/")
    motion, solver = name.split("-")
    info = ModelInfo(
        id=model_id,
        dataset=cast(Any, dataset),
        road="roundabout" if dataset == "round" else "highway",
        motion=motion,
        solver=solver,
        backend=cast(Any, backend),
        default=False,
        components=8,
        road_context="centre" if dataset == "round" else "lanes",
        history_steps=16,
        horizon_steps=25,
        input_bounds={},
        parameters=1,
        training={},
        metrics={"ade": ade},
        tested_on=cast(Any, tested_on),
        checkpoint=f"{model_id}.pt",
        sha256="0" * 64,
    )
    return LoadedModel(info=info, steps=16, batcher=cast(Batcher[Any, Any], None))


def _defaults(*models: LoadedModel) -> dict[str, str | None]:
    registry = ModelRegistry(Settings())
    for model in models:
        registry.add(model)
    return {road: registry.default_id(road) for road in ("roundabout", "highway")}


def test_best_ade_wins_when_no_onnx_model_is_close() -> None:
    best = _model("round/2xi-adams", 1.0, "torch")
    far = _model("round/2xi-rk4", 1.0 * (1 + DEFAULT_ADE_MARGIN) + 0.01, "onnx")
    assert _defaults(best, far)["roundabout"] == "round/2xi-adams"


def test_onnx_model_within_the_margin_beats_a_slightly_better_torch_model() -> None:
    best = _model("round/2xi-adams", 1.0, "torch")
    close = _model("round/2xi-heun", 1.04, "onnx")
    closer = _model("round/2xi-rk4", 1.03, "onnx")
    defaults = _defaults(best, close, closer, _model("highd/3xi-rk4", 0.3, "onnx"))
    assert defaults == {"roundabout": "round/2xi-rk4", "highway": "highd/3xi-rk4"}


@pytest.mark.parametrize("backend", ["onnx", "torch"])
def test_equal_ade_prefers_rk4(backend: str) -> None:
    a, b = _model("round/st-heun", 1.0, backend), _model("round/st-rk4", 1.0, backend)
    assert _defaults(a, b)["roundabout"] == "round/st-rk4"


def test_models_without_metrics_rank_last_and_no_model_gives_none() -> None:
    unknown = _model("round/st-rk4", float("nan"), "onnx")
    known = _model("round/ct-rk4", 3.0, "torch")
    assert _defaults(unknown, known) == {"roundabout": "round/ct-rk4", "highway": None}


def test_a_model_tested_on_unseen_sites_beats_one_tested_on_its_own_sites() -> None:
    own = _model("round/2xi-heun", 0.8, "onnx")
    unseen = _model("round/2xi-rk4", 1.3, "onnx", tested_on="unseen sites")
    worse = _model("round/st-rk4", 1.5, "onnx", tested_on="unseen sites")
    assert _defaults(own, unseen, worse)["roundabout"] == "round/2xi-rk4"
    assert _defaults(own)["roundabout"] == "round/2xi-heun"  # none tested elsewhere: as before


def test_every_road_type_of_the_registry_has_its_wire_schema_setting_and_warm_up_scene() -> None:
    """What a new road type needs besides its road class: each missing piece fails here by name."""
    from typing import get_args

    from mtpgo.datasets import DATASET_SPECS
    from mtpgo.service.schemas import ROAD_TYPES, RoadContext, RoadType
    from mtpgo.service.store import WARMUP_SCENES

    roads = {spec.road.wire_type for spec in DATASET_SPECS.values()}
    assert set(ROAD_TYPES) == set(get_args(RoadType)) == roads
    wire = {get_args(cls.model_fields["type"].annotation)[0] for cls in get_args(get_args(RoadContext)[0])}
    assert wire == roads  # one wire road schema per road type
    settings = Settings(default_highway_model="highd/uc-rk4")
    assert settings.default_model("highway") == "highd/uc-rk4"
    for road in roads:
        assert f"default_{road}_model" in Settings.model_fields, road
        assert WARMUP_SCENES[road].road.type == road
    with pytest.raises(ValueError, match="unknown road type 'crossing'; valid: highway, roundabout"):
        settings.default_model("crossing")
