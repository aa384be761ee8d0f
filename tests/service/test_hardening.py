"""Regression tests of issue 17's input items on the fake service: each request below once got a 500,
a hang or a wrong 200."""

from __future__ import annotations

import copy
import itertools
import json
from typing import Any

import numpy as np
import pytest
from _service_fakes import FakeService, fake_registry

from mtpgo.service.prepare import PreparedScene, SceneOutput
from mtpgo.service.registry import ModelRegistry
from mtpgo.service.settings import Settings


def _agent(body: dict[str, Any], j: int = 0) -> dict[str, Any]:
    agent: dict[str, Any] = body["scenes"][0]["agents"][j]
    return agent


def _raw_post(service: FakeService, text: str) -> Any:
    return service.request(
        "POST", "/predict", content=text.encode(), headers={"content-type": "application/json"}
    )


@pytest.mark.parametrize("agent_id", [2**63, -(2**63) - 1, 10**30, 2**53])
def test_agent_id_outside_the_json_safe_range_is_422(
    service: FakeService, roundabout_body: dict[str, Any], agent_id: int
) -> None:
    _agent(roundabout_body)["id"] = agent_id
    r = service.post("/predict", roundabout_body)
    assert r.status_code == 422, r.text
    assert [e["path"] for e in r.json()["errors"]] == ["scenes[0].agents[0].id"]


def test_lone_surrogate_id_is_422(service: FakeService, roundabout_body: dict[str, Any]) -> None:
    _agent(roundabout_body)["id"] = "SURROGATE"
    text = json.dumps(roundabout_body).replace('"SURROGATE"', '"\\ud800"')
    r = _raw_post(service, text)
    assert r.status_code == 422, r.text
    assert r.json()["errors"][0]["path"] == "scenes[0].agents[0].id"


def test_empty_string_id_in_options_is_refused_by_the_schema(
    service: FakeService, roundabout_body: dict[str, Any]
) -> None:
    roundabout_body["options"] = {"agents": [""]}
    r = service.post("/predict", roundabout_body)
    assert r.status_code == 422 and r.json()["errors"][0]["path"] == "options.agents[0]"


def _microsecond_jumps(body: dict[str, Any]) -> None:
    """Six states 1 us apart jumping +-900 km: the input that hung the dopri5 runner."""
    agent = _agent(body)
    t0 = agent["history"][-1]["t"]
    agent["history"] = [{"t": t0 - (5 - k) * 1e-6, "x": 9e5 * (-1) ** k, "y": 0.0} for k in range(6)]


def _straight_100_km_per_s(body: dict[str, Any]) -> None:
    agent = _agent(body)
    t0 = agent["history"][-1]["t"]
    agent["history"] = [{"t": t0 - (5 - k) * 0.2, "x": 2e4 * k - 5e5, "y": 0.0} for k in range(6)]


@pytest.mark.parametrize("mutate", [_microsecond_jumps, _straight_100_km_per_s])
def test_estimated_velocity_keeps_the_bounds_of_a_given_one(
    service: FakeService, roundabout_body: dict[str, Any], mutate: Any
) -> None:
    mutate(roundabout_body)
    r = service.post("/predict", roundabout_body)
    assert r.status_code == 422, r.text
    (error,) = r.json()["errors"]
    assert error["type"] == "estimate_out_of_range"
    assert error["path"].startswith("scenes[0].agents[0].history[")
    assert error["message"].startswith(repr(_agent(roundabout_body)["id"]).join(["agent ", ":"]))
    assert not any(service.runners[m].ran for m in service.runners)  # refused before any inference


def test_estimated_acceleration_keeps_its_bound(
    service: FakeService, roundabout_body: dict[str, Any]
) -> None:
    agent = _agent(roundabout_body)
    t0 = agent["history"][-1]["t"]
    # speeds within 1000 m/s, but from -900 to +900 m/s in 0.2 s: 9000 m/s^2
    xs = [0.0, -180.0, -360.0, -180.0, 0.0, 180.0]
    agent["history"] = [{"t": t0 - (5 - k) * 0.2, "x": x, "y": 0.0} for k, x in enumerate(xs)]
    r = service.post("/predict", roundabout_body)
    assert r.status_code == 422, r.text
    assert r.json()["errors"][0]["path"].endswith(".ax")


def test_agents_per_request_limit_is_413(make_service: Any, roundabout_body: dict[str, Any]) -> None:
    service = make_service(max_request_agents=3)
    roundabout_body["scenes"].append(copy.deepcopy(roundabout_body["scenes"][0]))  # 2 x 2 agents
    r = service.post("/predict", roundabout_body)
    assert r.status_code == 413 and r.json()["errors"][0]["type"] == "too_many_agents", r.text


@pytest.mark.parametrize("value", [[1e9, 0.0], [0.0, -1e300]])
def test_roundabout_centre_is_bounded(
    service: FakeService, roundabout_body: dict[str, Any], value: Any
) -> None:
    roundabout_body["scenes"][0]["road"]["centre"] = value
    r = service.post("/predict", roundabout_body)
    assert r.status_code == 422 and r.json()["errors"][0]["path"].startswith("scenes[0].road.centre")


def test_lane_markings_are_bounded(service: FakeService, highway_body: dict[str, Any]) -> None:
    highway_body["scenes"][0]["road"]["lane_markings"] = [0.0, 3.5, 1e12]
    r = service.post("/predict", highway_body)
    assert r.status_code == 422 and r.json()["errors"][0]["path"].startswith("scenes[0].road.lane_markings")


def _scripted(service: FakeService, model_id: str, fill: float) -> None:
    """Make a fake model answer ``fill`` everywhere in its means (NaN, or far away)."""
    fake = service.runners[model_id]

    def run(scenes: list[PreparedScene]) -> list[SceneOutput]:
        outs = fake(scenes)
        return [SceneOutput(o.pi, np.full_like(o.mean, fill), o.cov) for o in outs]

    service.registry.models[model_id].batcher._run = run


def test_non_finite_output_is_a_counted_500(service: FakeService, roundabout_body: dict[str, Any]) -> None:
    _scripted(service, "round/2xi-rk4", float("nan"))
    r = service.post("/predict", roundabout_body)
    assert r.status_code == 500 and r.json()["code"] == "non_finite_prediction", r.text
    assert 'mtpgo_errors_total{code="non_finite_prediction"} 1.0' in service.get("/metrics").text


def test_absurd_means_are_422(service: FakeService, roundabout_body: dict[str, Any]) -> None:
    _scripted(service, "round/2xi-rk4", -1.8e13)  # what a fixed-step model answered the 1 us history
    r = service.post("/predict", roundabout_body)
    assert r.status_code == 422 and r.json()["errors"][0]["type"] == "prediction_out_of_range", r.text


def test_health_is_reported_per_road_type() -> None:
    settings = Settings()
    registry, _ = fake_registry(settings, service_metrics(), model_ids=("highd/2xi-rk4",))
    health = registry.health()
    assert not health.ready and health.reason is not None and "roundabout" in health.reason
    assert health.roads == {"highway": "highd/2xi-rk4", "roundabout": None}
    assert str(settings.model_store) not in (health.reason or "")


def test_errors_name_no_store_path(tmp_path: Any) -> None:
    settings = Settings(model_store=tmp_path / "secret-place")
    registry = ModelRegistry(settings)
    registry.finalize()
    assert "secret-place" not in (registry.health().reason or "")
    with pytest.raises(Exception) as caught:
        registry.resolve(None, "highway", ("scenes", 0))
    assert "secret-place" not in str(caught.value)


def test_queue_full_answers_are_counted(make_service: Any, roundabout_body: dict[str, Any]) -> None:
    import asyncio

    service = make_service(queue_size=1)
    runner = service.runners["round/2xi-rk4"]
    held = copy.deepcopy(roundabout_body)
    held["scenes"][0]["id"] = "hold"

    async def burst() -> list[int]:
        first = asyncio.ensure_future(service.arequest("POST", "/predict", json=held))
        assert await asyncio.to_thread(runner.started.wait, 5.0), "the held request never ran"
        rest = [
            asyncio.ensure_future(service.arequest("POST", "/predict", json=roundabout_body))
            for _ in range(4)
        ]
        # the queue holds one of them; the other three are refused at once, while the first is held
        for refused in itertools.islice(asyncio.as_completed(rest, timeout=10.0), 3):
            assert (await refused).status_code == 503
        runner.release.set()
        return [r.status_code for r in [await first, *await asyncio.gather(*rest)]]

    codes = asyncio.run(burst())
    full = codes.count(503)
    assert full == 3 and codes[0] == 200 and codes.count(200) == 2
    assert f'mtpgo_errors_total{{code="queue_full"}} {float(full)}' in service.get("/metrics").text


def service_metrics() -> Any:
    from mtpgo.service.metrics import ServiceMetrics

    return ServiceMetrics()


def test_head_and_options_on_get_routes(service: FakeService) -> None:
    head = service.request("HEAD", "/models")
    assert head.status_code == 200 and head.content == b""
    options = service.request("OPTIONS", "/models/round/2xi-rk4")
    assert options.status_code == 204 and set(options.headers["allow"].split(", ")) == {
        "GET",
        "HEAD",
        "OPTIONS",
    }
    assert service.request("OPTIONS", "/predict").headers["allow"] == "OPTIONS, POST"
    assert service.request("HEAD", "/predict").status_code == 405
