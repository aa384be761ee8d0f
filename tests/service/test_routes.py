"""Routes against fake models: answers in the client's frame, options, model table, health, metrics."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest
from _service_fakes import LATERAL, WEIGHTS, FakeService

from mtpgo.scene import DT, HORIZON_STEPS


def _cv_expected(agent: dict[str, Any]) -> np.ndarray:
    """Constant-velocity extrapolation (H, 2) of an agent whose history is linear in time."""
    h = agent["history"]
    p0 = np.array([h[-1]["x"], h[-1]["y"]])
    v = (p0 - np.array([h[-2]["x"], h[-2]["y"]])) / (h[-1]["t"] - h[-2]["t"])
    return p0 + v * (DT * np.arange(1, HORIZON_STEPS + 1))[:, None]


def test_roundabout_prediction_in_client_frame(service: FakeService, roundabout_body: dict[str, Any]) -> None:
    roundabout_body["options"] = {}
    r = service.post("/predict", roundabout_body)
    assert r.status_code == 200, r.text
    body = r.json()
    (scene,) = body["scenes"]
    assert scene["model"] == "round/2xi-rk4" and scene["backend"] == "torch" and scene["id"] == "roundabout-1"
    assert scene["t0"] == 100.0
    assert scene["timestamps"] == pytest.approx([100.0 + DT * k for k in range(1, 26)])
    request_agents = roundabout_body["scenes"][0]["agents"]
    assert [a["id"] for a in scene["agents"]] == [a["id"] for a in request_agents]
    for agent, sent in zip(scene["agents"], request_agents, strict=True):
        first, second = agent["components"]
        assert [first["weight"], second["weight"]] == pytest.approx(WEIGHTS)
        expected = _cv_expected(sent)
        np.testing.assert_allclose(first["means"], expected, atol=1e-3)
        np.testing.assert_allclose(
            second["means"], expected + np.array([0.0, LATERAL]), atol=1e-3
        )  # translated only
        cov = np.array(first["covariances"])
        assert cov.shape == (25, 2, 2)
        np.testing.assert_allclose(cov[:, 0, 1], 0.02, atol=1e-6)


@pytest.mark.parametrize(("direction", "lateral_sign"), [(2, -1.0), (1, 1.0)])
def test_highway_y_down_frame_round_trip(
    service: FakeService, highway_body: dict[str, Any], direction: int, lateral_sign: float
) -> None:
    """y-down client frame: scene +y (left of travel) is client -y for direction 2 and +y for 1."""
    scene_in = highway_body["scenes"][0]
    scene_in["road"]["driving_direction"] = direction
    if direction == 1:  # drive toward -x
        for agent in scene_in["agents"]:
            for s in agent["history"]:
                s["x"] = -s["x"]
    r = service.post("/predict", highway_body)
    assert r.status_code == 200, r.text
    (scene,) = r.json()["scenes"]
    assert scene["model"] == "highd/2xi-rk4"
    for agent, sent in zip(scene["agents"], scene_in["agents"], strict=True):
        first, second = agent["components"]
        expected = _cv_expected(sent)
        np.testing.assert_allclose(first["means"], expected, atol=1e-3)
        np.testing.assert_allclose(
            second["means"], expected + np.array([0.0, lateral_sign * LATERAL]), atol=1e-3
        )
        np.testing.assert_allclose(np.array(first["covariances"])[:, 0, 1], -0.02, atol=1e-6)  # y mirrored


def test_options_agents_components_covariances(service: FakeService, roundabout_body: dict[str, Any]) -> None:
    roundabout_body["options"] = {"agents": [9], "components": 1, "covariances": False, "decimals": 2}
    r = service.post("/predict", roundabout_body)
    assert r.status_code == 200, r.text
    (agent,) = r.json()["scenes"][0]["agents"]
    assert agent["id"] == 9
    (component,) = agent["components"]
    assert component["weight"] == 1.0  # top-1 renormalised
    assert component["covariances"] is None
    assert all(round(v, 2) == v for step in component["means"] for v in step)


def test_timing_body_and_header(service: FakeService, roundabout_body: dict[str, Any]) -> None:
    r = service.post("/predict", roundabout_body)
    timing = r.json()["timing"]
    assert timing["batch_size"] == 2 and timing["batch_scenes"] == 1
    assert 0 <= timing["queue_ms"] <= timing["total_ms"] and 0 <= timing["inference_ms"] <= timing["total_ms"]
    header = r.headers["server-timing"]
    for name in ("queue;dur=", "inference;dur=", "total;dur=", 'batch;desc="2 agents in 1 scenes"'):
        assert name in header


def test_single_scene_body_and_multi_scene_multi_model(
    service: FakeService, roundabout_body: dict[str, Any], highway_body: dict[str, Any]
) -> None:
    single = service.post("/predict", roundabout_body["scenes"][0])  # a bare scene is a list of one
    assert single.status_code == 200 and len(single.json()["scenes"]) == 1
    mixed = {"scenes": [highway_body["scenes"][0], roundabout_body["scenes"][0], highway_body["scenes"][0]]}
    r = service.post("/predict", mixed)
    assert r.status_code == 200, r.text
    assert [s["model"] for s in r.json()["scenes"]] == ["highd/2xi-rk4", "round/2xi-rk4", "highd/2xi-rk4"]
    assert service.runners["highd/2xi-rk4"].batches[-1] == 2  # both highway scenes in one work item


def test_explicit_model_and_per_scene_override(service: FakeService, roundabout_body: dict[str, Any]) -> None:
    roundabout_body["model"] = "round/2xi-rk4"
    assert service.post("/predict", roundabout_body).status_code == 200
    roundabout_body["scenes"][0]["model"] = "highd/2xi-rk4"  # wrong road for that model
    r = service.post("/predict", roundabout_body)
    assert r.status_code == 422
    assert r.json()["errors"][0]["path"] == "scenes[0].road.type"


def test_unknown_model_is_404(service: FakeService, roundabout_body: dict[str, Any]) -> None:
    for model_id in ("round/9xi-rk4", "../../etc/passwd", "round/2xi-rk4/../x"):
        roundabout_body["model"] = model_id
        r = service.post("/predict", roundabout_body)
        assert r.status_code == 404 and r.json()["code"] == "model_not_found"
        assert service.get(f"/models/{model_id}").status_code == 404


def test_models_listing(service: FakeService) -> None:
    listing = service.get("/models").json()
    assert [m["id"] for m in listing["models"]] == ["highd/2xi-rk4", "round/2xi-rk4"]
    assert listing["defaults"] == {"highway": "highd/2xi-rk4", "roundabout": "round/2xi-rk4"}
    assert all(m["default"] for m in listing["models"])
    one = service.get("/models/round/2xi-rk4").json()
    assert one["road"] == "roundabout" and one["backend"] == "torch" and one["input_bounds"]


def test_configured_default_missing_is_503_and_not_ready(make_service: Any, roundabout_body: dict) -> None:
    service = make_service(default_roundabout_model="round/st-rk4")
    r = service.post("/predict", roundabout_body)
    assert r.status_code == 503 and "round/st-rk4" in r.json()["message"]
    ready = service.get("/health/ready")
    assert ready.status_code == 503 and "round/st-rk4" in ready.json()["reason"]
    assert service.get("/health/live").status_code == 200


def test_health_and_metrics(service: FakeService, roundabout_body: dict[str, Any]) -> None:
    ready = service.get("/health/ready")
    assert ready.status_code == 200 and ready.json() == {
        "status": "ok",
        "ready": True,
        "reason": None,
        "models": 2,
        "skipped": 0,
        "roads": {"highway": "highd/2xi-rk4", "roundabout": "round/2xi-rk4"},
        "skipped_checkpoints": [],
    }
    service.post("/predict", roundabout_body)
    bad = copy.deepcopy(roundabout_body)
    bad["scenes"][0]["agents"][0]["class"] = "tank"
    service.post("/predict", bad)
    text = service.get("/metrics").text
    assert 'mtpgo_requests_total{method="POST",route="/predict",status="200"} 1.0' in text
    assert 'mtpgo_requests_total{method="POST",route="/predict",status="422"} 1.0' in text
    for family in (
        "mtpgo_queue_wait_seconds_bucket",
        "mtpgo_inference_seconds_bucket",
        "mtpgo_batch_agents_bucket",
    ):
        assert f'{family}{{le="1.0",model="round/2xi-rk4"}}' in text
    assert 'mtpgo_queue_depth{model="round/2xi-rk4"} 0.0' in text


def test_openapi_has_worked_example(service: FakeService) -> None:
    doc = service.get("/openapi.json").json()
    request = doc["components"]["schemas"]["PredictRequest"]
    assert request["examples"][0]["scenes"][0]["id"] == "roundabout-1"
    assert set(doc["paths"]) >= {"/predict", "/models", "/models/{model_id}", "/health/live", "/health/ready"}
    assert service.get("/docs").status_code == 200
