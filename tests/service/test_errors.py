"""Bad input, limits and overload: the status code and the JSON path of the offending field."""

from __future__ import annotations

import asyncio
import copy
import math
from collections.abc import Callable
from typing import Any

import httpx
import pytest
from _service_fakes import FakeService

Mutate = Callable[[dict[str, Any]], None]


def _set(path: tuple[str | int, ...], value: Any) -> Mutate:
    def mutate(body: dict[str, Any]) -> None:
        node: Any = body
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value

    return mutate


def _hist(agent: int) -> tuple[str | int, ...]:
    return ("scenes", 0, "agents", agent, "history")


def _drop_state(body: dict[str, Any]) -> None:
    del body["scenes"][0]["agents"][0]["history"][2]  # a 0.4 s gap in a 0.2 s history


def _shorten(body: dict[str, Any]) -> None:
    agent = body["scenes"][0]["agents"][0]
    agent["history"] = agent["history"][-1:]  # one state and no velocities


def _duplicate(body: dict[str, Any]) -> None:
    body["scenes"][0]["agents"][1]["id"] = body["scenes"][0]["agents"][0]["id"]


def _partial_velocity(body: dict[str, Any]) -> None:
    body["scenes"][0]["agents"][0]["history"][3]["vx"] = 1.0


def _late_agent(body: dict[str, Any]) -> None:
    body["scenes"][0]["agents"][1]["history"].pop()  # ends 0.2 s before t0


def _highway_road(body: dict[str, Any]) -> None:
    body["model"] = "round/2xi-rk4"
    body["scenes"][0]["road"] = {"type": "highway", "lane_markings": [0.0, 3.5], "driving_direction": 2}


# (mutation, expected path, expected type); the body is the roundabout worked example
CASES_422: dict[str, tuple[Mutate, str, str]] = {
    "nan": (_set((*_hist(0), 2, "x"), math.nan), "scenes[0].agents[0].history[2].x", "finite_number"),
    "inf": (_set((*_hist(1), 0, "vx"), math.inf), "scenes[0].agents[1].history[0].vx", "finite_number"),
    "non_increasing": (_set((*_hist(0), 3, "t"), 99.2), "scenes[0].agents[0].history[3].t", "time_order"),
    "gap": (_drop_state, "scenes[0].agents[0].history[2].t", "time_gap"),
    "coarse": (
        _set(("scenes", 0, "agents", 1, "history", 0, "t"), 99.2),
        "scenes[0].agents[1].history[1].t",
        "sampling_rate",
    ),
    "too_few": (_shorten, "scenes[0].agents[0].history", "too_few_states"),
    "duplicate_id": (_duplicate, "scenes[0].agents[1].id", "duplicate_id"),
    "unknown_class": (
        _set(("scenes", 0, "agents", 0, "class"), "tank"),
        "scenes[0].agents[0].class",
        "value_error",
    ),
    "partial_field": (_partial_velocity, "scenes[0].agents[0].history[3].vx", "partial_field"),
    "not_at_t0": (_late_agent, "scenes[0].agents[1].history[1].t", "not_at_prediction_time"),
    "road_mismatch": (_highway_road, "scenes[0].road.type", "road_mismatch"),
    "unknown_target": (_set(("scenes", 0, "target"), 42), "scenes[0].target", "unknown_agent"),
    "unknown_option_agent": (_set(("options", "agents"), [7, 8]), "options.agents[1]", "unknown_agent"),
    "bad_road_tag": (_set(("scenes", 0, "road"), {"type": "parking"}), "scenes[0].road", "union_tag_invalid"),
    "bad_id_type": (_set(("scenes", 0, "agents", 0, "id"), [1]), "scenes[0].agents[0].id", "int_type"),
    "extra_field": (_set(("scenes", 0, "weather"), "rain"), "scenes[0].weather", "extra_forbidden"),
    "negative_length": (
        _set(("scenes", 0, "agents", 0, "length"), -1),
        "scenes[0].agents[0].length",
        "greater_than",
    ),
}


@pytest.mark.parametrize("case", sorted(CASES_422))
def test_invalid_input_is_422_with_path(
    service: FakeService, roundabout_body: dict[str, Any], case: str
) -> None:
    mutate, path, kind = CASES_422[case]
    mutate(roundabout_body)
    content = httpx.Request("POST", "/", json=roundabout_body).content if case not in {"nan", "inf"} else None
    if content is None:  # json.dumps writes NaN / Infinity literals, which Python's parser accepts
        import json

        content = json.dumps(roundabout_body).encode()
    r = service.request("POST", "/predict", content=content, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["code"] == "validation_error"
    assert (path, kind) in [(e["path"], e["type"]) for e in body["errors"]], body
    assert not service.runners["round/2xi-rk4"].ran  # nothing reached the model


def test_every_bad_agent_is_reported(service: FakeService, roundabout_body: dict[str, Any]) -> None:
    _set((*_hist(0), 2, "t"), 99.0)(roundabout_body)
    _late_agent(roundabout_body)
    r = service.post("/predict", roundabout_body)
    paths = {e["path"] for e in r.json()["errors"]}
    assert {"scenes[0].agents[0].history[2].t", "scenes[0].agents[1].history[1].t"} <= paths


def test_malformed_json_is_422(service: FakeService) -> None:
    r = service.request("POST", "/predict", content=b"{nope", headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["errors"][0]["type"] == "json_invalid"


@pytest.mark.parametrize(
    ("limits", "path"),
    [
        ({"max_scenes": 1}, "scenes"),
        ({"max_agents": 1}, "scenes[0].agents"),
        ({"max_history": 4}, "scenes[0].agents[0].history"),
    ],
)
def test_limits_are_413(make_service: Any, roundabout_body: dict[str, Any], limits: dict, path: str) -> None:
    service = make_service(**limits)
    roundabout_body["scenes"].append(copy.deepcopy(roundabout_body["scenes"][0]))
    r = service.post("/predict", roundabout_body)
    assert r.status_code == 413 and r.json()["errors"][0]["path"] == path


def test_body_over_limit_is_413(make_service: Any, roundabout_body: dict[str, Any]) -> None:
    service = make_service(max_body_bytes=2048)
    big = json_bytes(roundabout_body) + b" " * 4096
    r = service.request("POST", "/predict", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413 and r.json()["code"] == "payload_too_large"

    async def chunks() -> Any:  # no Content-Length: counted while streaming
        yield big[:1500]
        yield big[1500:]

    r = service.request("POST", "/predict", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413 and r.json()["code"] == "payload_too_large"


def json_bytes(body: Any) -> bytes:
    return httpx.Request("POST", "/", json=body).content


def test_failing_batch_is_500_and_runner_goes_on(
    service: FakeService, roundabout_body: dict[str, Any]
) -> None:
    roundabout_body["scenes"][0]["id"] = "boom"
    r = service.post("/predict", roundabout_body)
    assert r.status_code == 500 and r.json()["code"] == "inference_failed"
    roundabout_body["scenes"][0]["id"] = "fine"
    assert service.post("/predict", roundabout_body).status_code == 200


def test_deadline_is_504(make_service: Any, roundabout_body: dict[str, Any]) -> None:
    service = make_service(request_timeout_s=0.2)
    runner = service.runners["round/2xi-rk4"]
    held, late, fine = (copy.deepcopy(roundabout_body) for _ in range(3))
    held["scenes"][0]["id"], late["scenes"][0]["id"], fine["scenes"][0]["id"] = "hold", "late", "fine"

    async def run() -> list[httpx.Response]:
        first = asyncio.ensure_future(service.arequest("POST", "/predict", json=held))
        assert await asyncio.to_thread(runner.started.wait, 5.0), "the held request never ran"
        second = await service.arequest("POST", "/predict", json=late)  # expires behind `first`
        answered = await first
        runner.release.set()
        # FIFO: once `fine` is answered, the batcher has dealt with the expired `late` too
        return [answered, second, await service.arequest("POST", "/predict", json=fine)]

    first, second, third = asyncio.run(run())
    assert first.status_code == 504 and first.json()["code"] == "deadline_exceeded"
    assert second.status_code == 504 and third.status_code == 200
    assert runner.ran == ["hold", "fine"]  # the expired request was answered, not computed


def test_queue_full_is_503_with_retry_after(make_service: Any, roundabout_body: dict[str, Any]) -> None:
    service = make_service(queue_size=1, retry_after_s=3)
    runner = service.runners["round/2xi-rk4"]
    held = copy.deepcopy(roundabout_body)
    held["scenes"][0]["id"] = "hold"

    async def burst() -> list[httpx.Response]:
        first = asyncio.ensure_future(service.arequest("POST", "/predict", json=held))
        # `first` is running: the queue is empty again
        assert await asyncio.to_thread(runner.started.wait, 5.0), "the held request never ran"
        rest = [
            asyncio.ensure_future(service.arequest("POST", "/predict", json=roundabout_body))
            for _ in range(3)
        ]
        while sum(r.done() for r in rest) < 2:  # one waits in the queue, two are turned away
            await asyncio.wait([r for r in rest if not r.done()], return_when=asyncio.FIRST_COMPLETED)
        assert not first.done() and sum(r.done() for r in rest) == 2
        runner.release.set()
        return [await first, *[await r for r in rest]]

    responses = asyncio.run(burst())
    codes = sorted(r.status_code for r in responses)
    assert codes == [200, 200, 503, 503]
    full = next(r for r in responses if r.status_code == 503)
    assert full.headers["retry-after"] == "3" and full.json()["code"] == "queue_full"


@pytest.mark.parametrize("markings", [[0.0, 3.5, 3.5], [0.0, 5e-324, 3.5], [7.0, 3.5, 3.2]])
def test_lane_markings_closer_than_a_lane_are_refused(markings: list[float]) -> None:
    """Repeated or nearly equal markings (the fuzz test found 5e-324) would divide by ~0 in d_y."""
    from pydantic import ValidationError

    from mtpgo.service.schemas import MIN_LANE_WIDTH, HighwayRoadInput

    with pytest.raises(ValidationError, match=f"at least {MIN_LANE_WIDTH:g} m apart"):
        HighwayRoadInput(type="highway", lane_markings=markings, driving_direction=2)
    assert HighwayRoadInput(type="highway", lane_markings=[3.5, 0.0, 7.0], driving_direction=1).lane_markings
