"""Fixtures of the service tests: apps on fake models (in process) and a real-checkpoint store."""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import torch
from _service_fakes import (
    BAD_CHECKPOINTS,
    STORE_MODELS,
    FakeService,
    checkpoint_name,
    fake_registry,
)

from mtpgo.models.build import build_model, save_checkpoint
from mtpgo.service.app import create_app
from mtpgo.service.deps import get_registry
from mtpgo.service.settings import Settings
from mtpgo.service.wire_examples import EXAMPLE_HIGHWAY_SCENE, EXAMPLE_REQUEST

torch.set_num_threads(1)


@pytest.fixture
def make_service(tmp_path: Path) -> Iterator[Callable[..., FakeService]]:
    """Factory: ``make_service(**settings)`` -> a :class:`FakeService` (stopped at teardown)."""
    made: list[FakeService] = []

    def make(**overrides: Any) -> FakeService:
        settings = Settings(model_store=tmp_path / "no-store", **overrides)
        app = create_app(settings)
        registry, runners = fake_registry(settings, app.state.metrics)
        app.dependency_overrides[get_registry] = lambda: registry
        registry.start()
        made.append(FakeService(app, registry, runners, settings))
        return made[-1]

    yield make
    for service in made:
        service.registry.stop()


@pytest.fixture
def service(make_service: Callable[..., FakeService]) -> FakeService:
    """A fake service with default settings."""
    return make_service()


@pytest.fixture(scope="session")
def model_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A model store with :data:`STORE_MODELS` and :data:`BAD_CHECKPOINTS` (ONNX cache inside)."""
    store = tmp_path_factory.mktemp("store")
    for i, config in enumerate(STORE_MODELS):
        torch.manual_seed(i)
        meta = {"metrics": {"ade": 1.0 + i, "fde": 2.0 + i}, "training": {"data": "none (random weights)"}}
        save_checkpoint(store / checkpoint_name(config.model_id), build_model(config), meta)
    (store / BAD_CHECKPOINTS[0]).write_bytes(b"this is not a checkpoint")
    old = torch.load(store / checkpoint_name(STORE_MODELS[0].model_id), weights_only=True)
    old["version"] = 0
    (store / BAD_CHECKPOINTS[1]).parent.mkdir()
    torch.save(old, store / BAD_CHECKPOINTS[1])
    return store


@pytest.fixture(scope="session")
def onnx_cache(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """ONNX graphs kept across test sessions (keyed by checkpoint hash and code fingerprint, so a
    changed model implementation re-exports; the seeded checkpoints hash the same every run)."""
    cache = getattr(request.config, "cache", None)
    return Path(cache.mkdir("mtpgo-onnx")) if cache is not None else tmp_path_factory.mktemp("onnx")


@pytest.fixture
def roundabout_body() -> dict[str, Any]:
    """The worked example request (one roundabout scene), a fresh copy."""
    return copy.deepcopy(EXAMPLE_REQUEST)


@pytest.fixture
def highway_body() -> dict[str, Any]:
    """One highway scene in highD's y-down frame, a fresh copy."""
    return {"scenes": [copy.deepcopy(EXAMPLE_HIGHWAY_SCENE)]}
