"""The client's exception tree per HTTP status, readiness probing and configuration."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import httpx
import mtpgo_client
import pytest
from mtpgo_client import (
    APIError,
    APIResponseValidationError,
    APIStatusError,
    BadRequestError,
    Client,
    InternalServerError,
    MtpgoError,
    NotFoundError,
    RateLimitError,
    RequestTooLargeError,
    ServiceUnavailableError,
    UnprocessableEntityError,
)
from mtpgo_client._exceptions import make_status_error

from mtpgo.service.wire_examples import EXAMPLE_REQUEST

SCENE: dict[str, Any] = EXAMPLE_REQUEST["scenes"][0]

# The exception each status maps to (the specification of make_status_error).
STATUS_ERRORS: dict[int, type[APIStatusError]] = {
    400: BadRequestError,
    401: APIStatusError,
    404: NotFoundError,
    405: APIStatusError,
    413: RequestTooLargeError,
    422: UnprocessableEntityError,
    429: RateLimitError,
    500: InternalServerError,
    503: ServiceUnavailableError,
    504: InternalServerError,
}


def _mock(handler: Callable[[httpx.Request], httpx.Response], **kwargs: Any) -> Client:
    return Client(
        "http://mtpgo.test", http_client=httpx.Client(transport=httpx.MockTransport(handler)), **kwargs
    )


def _error_body(code: str, path: str | None = None) -> dict[str, Any]:
    errors = [] if path is None else [{"path": path, "message": "must be finite", "type": "finite_number"}]
    return {"code": code, "message": f"{code} happened", "errors": errors}


@pytest.mark.parametrize("status", sorted(STATUS_ERRORS))
def test_status_maps_to_its_exception(status: int) -> None:
    def handler(_request: httpx.Request) -> httpx.Response:
        return httpx.Response(status, json=_error_body("some_code"), headers={"Retry-After": "2"})

    with _mock(handler, max_retries=0) as client, pytest.raises(APIStatusError) as info:
        client.predict(SCENE)
    error = info.value
    assert type(error) is STATUS_ERRORS[status]
    assert isinstance(error, APIError) and isinstance(error, MtpgoError)
    assert error.status_code == status and error.code == "some_code" and error.retry_after == 2.0
    assert f"Error code: {status} - some_code happened" == str(error)
    assert error.request.url.path == "/predict" and error.response.status_code == status


def test_make_status_error_covers_every_status_class() -> None:
    """Any 4xx/5xx gets an APIStatusError; the named subclasses exactly for their statuses."""
    named = {cls for cls in STATUS_ERRORS.values() if cls is not APIStatusError}
    assert {cls.__name__ for cls in named} <= set(mtpgo_client.__all__)
    for status in range(400, 600):
        error = make_status_error(httpx.Response(status, request=httpx.Request("GET", "http://x/")))
        expected = STATUS_ERRORS.get(status, InternalServerError if status >= 500 else APIStatusError)
        assert type(error) is expected, status


def test_unprocessable_entity_carries_the_json_path() -> None:
    path = "scenes[0].agents[1].history[2].x"

    def handler(_request: httpx.Request) -> httpx.Response:
        body = _error_body("validation_error", path)
        body["errors"].append({"path": "scenes[0].road", "message": "m", "type": "t"})
        return httpx.Response(422, json=body)

    with _mock(handler) as client, pytest.raises(UnprocessableEntityError) as info:
        client.predict(SCENE)
    assert info.value.path == path
    assert info.value.paths == [path, "scenes[0].road"]
    assert info.value.errors[0].type == "finite_number"


def test_non_json_error_body_still_maps() -> None:
    with (
        _mock(lambda _r: httpx.Response(502, text="<html>bad gateway</html>"), max_retries=0) as client,
        pytest.raises(InternalServerError) as info,
    ):
        client.models()
    assert info.value.code is None and info.value.body == "<html>bad gateway</html>"


def test_unexpected_success_body_raises_response_validation_error() -> None:
    with _mock(lambda _r: httpx.Response(200, json={"models": "nope"})) as client:
        with pytest.raises(APIResponseValidationError) as info:
            client.models()
        assert info.value.body == {"models": "nope"}
        with pytest.raises(APIResponseValidationError):
            Client(
                "http://x",
                http_client=httpx.Client(
                    transport=httpx.MockTransport(lambda _r: httpx.Response(200, text="ok"))
                ),
            ).health()


def test_ready_returns_not_ready_without_retrying() -> None:
    calls: list[str] = []
    not_ready = {"status": "not_ready", "ready": False, "reason": "warming up", "models": 0, "skipped": 0}

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request.url.path)
        return httpx.Response(503, json=not_ready)

    with _mock(handler, max_retries=3) as client:
        status = client.ready()
    assert calls == ["/health/ready"] and not status.ready and status.reason == "warming up"


def test_wait_until_ready_polls_until_ready() -> None:
    answers = [httpx.ConnectError("refused"), 503, 200]
    sleeps: list[float] = []

    def handler(_request: httpx.Request) -> httpx.Response:
        answer = answers.pop(0)
        if isinstance(answer, Exception):
            raise answer
        ready = answer == 200
        return httpx.Response(
            answer, json={"status": "ok" if ready else "not_ready", "ready": ready, "models": 2}
        )

    with _mock(handler, max_retries=0) as client:
        client._sleep = sleeps.append
        assert client.wait_until_ready(timeout=30).models == 2
    assert answers == [] and len(sleeps) == 2


def test_wait_until_ready_times_out() -> None:
    body = {"status": "not_ready", "ready": False, "reason": "no model loaded for highway scenes"}
    with _mock(lambda _r: httpx.Response(503, json=body)) as client:
        client._sleep = lambda _s: None
        # the service's last reason travels with the error
        with pytest.raises(
            mtpgo_client.APITimeoutError, match=r"not ready after 0\.0 s: no model loaded for highway scenes"
        ):
            client.wait_until_ready(timeout=0.0)


def test_model_id_goes_into_the_path_unquoted_slash() -> None:
    paths: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        paths.append(request.url.raw_path.decode())
        return httpx.Response(404, json=_error_body("model_not_found"))

    with _mock(handler) as client, pytest.raises(NotFoundError):
        client.model("round/2xi heun")
    assert paths == ["/models/round/2xi%20heun"]


def test_base_url_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MTPGO_BASE_URL", "http://10.1.2.3:9000/")
    assert Client().base_url == "http://10.1.2.3:9000"
    assert Client("http://explicit:1").base_url == "http://explicit:1"
    monkeypatch.delenv("MTPGO_BASE_URL")
    assert Client().base_url == "http://127.0.0.1:8000"


def test_negative_max_retries_is_rejected() -> None:
    with pytest.raises(ValueError, match="max_retries must be >= 0, got -1"):
        Client(max_retries=-1)


def test_predict_body_wraps_one_scene_and_validates_options() -> None:
    sent: list[bytes] = []

    def handler(request: httpx.Request) -> httpx.Response:
        sent.append(request.content)
        return httpx.Response(400, json=_error_body("bad_request"))

    with _mock(handler) as client:
        with pytest.raises(BadRequestError):
            client.predict(SCENE, model="round/2xi-rk4", agents=[7], components=2, covariances=False)
        with pytest.raises(ValueError, match="decimals"):
            client.predict(SCENE, decimals=40)
    body = httpx.Response(200, content=sent[0]).json()
    assert body == {
        "scenes": [SCENE],
        "model": "round/2xi-rk4",
        "options": {"agents": [7], "components": 2, "covariances": False, "decimals": 6, "calibrated": True},
    }


def test_sdk_refuses_lane_markings_closer_than_the_server_accepts() -> None:
    from mtpgo_client.types.scene import MIN_LANE_WIDTH, HighwayRoad
    from pydantic import ValidationError

    from mtpgo.service.schemas import MIN_LANE_WIDTH as SERVER_MIN

    assert MIN_LANE_WIDTH == SERVER_MIN
    with pytest.raises(ValidationError, match=r"at least 0\.5 m apart"):
        HighwayRoad(type="highway", lane_markings=[0.0, 0.2, 3.7], driving_direction=2)
    assert HighwayRoad(type="highway", lane_markings=[0.0, 3.7], driving_direction=2).lane_markings
