"""Calibration in the service: both backends apply the library's calibration identically, ``/models``
reports it, and ``options.calibrated=false`` returns the raw mixture with the same means."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from fastapi.testclient import TestClient

from mtpgo.collate import collate_batch
from mtpgo.models.build import build_model, load_checkpoint, save_checkpoint
from mtpgo.models.calibration import CALIBRATION_METHOD, Calibration
from mtpgo.models.config import ModelConfig
from mtpgo.service.app import create_app
from mtpgo.service.backend import calibrate_output
from mtpgo.service.metrics import ServiceMetrics
from mtpgo.service.prepare import prepare_scene
from mtpgo.service.schemas import SceneInput
from mtpgo.service.settings import Settings
from mtpgo.service.store import load_model
from mtpgo.service.wire_examples import EXAMPLE_REQUEST

STEPS = 3
CALIBRATION = Calibration(
    (1.5, 2.5, 4.0), 1.8, CALIBRATION_METHOD, {"split": "val", "scenes": 1},
    size_exponent=(-0.3, 0.2, 0.0), ref_log_det=(-1.0, 0.5, 0.0),
)  # fmt: skip


@pytest.fixture(scope="module")
def calibrated_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One tiny, exportable roundabout model with a non-trivial calibration."""
    store = tmp_path_factory.mktemp("calibrated-store")
    torch.manual_seed(0)
    config = ModelConfig(
        dataset="round", motion="2xi", solver="rk4", hidden=8, components=3, history_steps=STEPS, horizon=3
    )
    model = build_model(config)
    model.calibration = CALIBRATION
    meta = {"metrics": {"ade": 1.0}, "calibration": {"evaluated_on": {"split": "test", "before": {}}}}
    save_checkpoint(store / "round" / "2xi-rk4.pt", model, meta)
    return store


@pytest.mark.parametrize("backend", ["onnx", "torch"])
def test_backends_apply_the_library_calibration(calibrated_store: Path, tmp_path: Path, backend: str) -> None:
    settings = Settings(model_store=calibrated_store, cache_dir=tmp_path / "onnx", backend=backend)
    loaded = load_model(calibrated_store / "round" / "2xi-rk4.pt", settings, ServiceMetrics())
    assert loaded.info.backend == backend
    assert loaded.calibration == CALIBRATION
    assert loaded.info.calibration is not None and loaded.info.calibration["temperature"] == 1.8
    assert loaded.info.calibration["evaluated_on"]["split"] == "test"
    scene = prepare_scene(SceneInput.model_validate(EXAMPLE_REQUEST["scenes"][0]), 0, "round", STEPS)
    (raw,) = loaded.batcher._run([scene])  # the backend's runner, as the batcher calls it
    served = calibrate_output(raw, CALIBRATION)
    model, _ = load_checkpoint(calibrated_store / "round" / "2xi-rk4.pt")
    with torch.no_grad():
        want = model.predict(collate_batch([scene.data]))
    np.testing.assert_allclose(served.pi, want.pi.numpy(), atol=1e-5)
    np.testing.assert_allclose(served.mean, want.mean.numpy(), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(served.cov, want.cov.numpy(), rtol=1e-3, atol=1e-5)
    np.testing.assert_array_equal(served.mean, raw.mean)
    np.testing.assert_allclose(served.cov[:, :, 2], 4.0 * raw.cov[:, :, 2], rtol=1e-6)  # g = 0 there
    assert not np.allclose(served.cov[:, :, 0], 1.5 * raw.cov[:, :, 0], rtol=1e-3)  # g = -0.3 there


def _predict(client: TestClient, calibrated: bool | None) -> dict[str, Any]:
    body: dict[str, Any] = {"scenes": EXAMPLE_REQUEST["scenes"], "options": {"decimals": 9}}
    if calibrated is not None:
        body["options"]["calibrated"] = calibrated
    answer = client.post("/predict", json=body)
    assert answer.status_code == 200, answer.text
    scene: dict[str, Any] = answer.json()["scenes"][0]
    return scene


def test_request_can_ask_for_the_raw_mixture(calibrated_store: Path, tmp_path: Path) -> None:
    settings = Settings(model_store=calibrated_store, cache_dir=tmp_path / "onnx", backend="torch")
    with TestClient(create_app(settings)) as client:
        for _ in range(600):  # the store loads in the background
            if client.get("/health/ready").status_code == 200:
                break
            time.sleep(0.05)
        info = client.get("/models").json()["models"][0]
        assert info["calibration"]["method"] == CALIBRATION_METHOD
        assert info["calibration"]["cov_scale"] == [1.5, 2.5, 4.0]
        assert info["calibration"]["size_exponent"] == [-0.3, 0.2, 0.0]
        default, raw = _predict(client, None), _predict(client, False)
    assert default["calibrated"] is True and raw["calibrated"] is False
    for cal_agent, raw_agent in zip(default["agents"], raw["agents"], strict=True):
        by_mean = {str(c["means"][0]): c for c in raw_agent["components"]}
        weights_cal = [c["weight"] for c in cal_agent["components"]]
        weights_raw = [c["weight"] for c in raw_agent["components"]]
        assert weights_cal[0] <= weights_raw[0] + 1e-9  # T > 1 flattens; the order is the same
        for comp in cal_agent["components"]:
            twin = by_mean[str(comp["means"][0])]  # same component, same means
            assert comp["means"] == twin["means"]
            np.testing.assert_allclose(
                np.array(comp["covariances"])[2], 4.0 * np.array(twin["covariances"])[2], rtol=1e-5, atol=1e-8
            )
