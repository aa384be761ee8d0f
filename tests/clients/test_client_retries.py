"""Client retries against a real loopback server: 503 + Retry-After, backoff, connection errors, timeouts.

The clients' ``_sleep`` is replaced by a recorder, so the waits the retry policy chose are checked
exactly and no test sleeps through a backoff.
"""

from __future__ import annotations

import asyncio
from typing import Any

import pytest
from _scripted_server import Answer, closed_port, scripted_server
from mtpgo_client import (
    APIConnectionError,
    APITimeoutError,
    AsyncClient,
    Client,
    InternalServerError,
    RateLimitError,
    ServiceUnavailableError,
    UnprocessableEntityError,
)
from mtpgo_client._constants import INITIAL_RETRY_DELAY, MAX_RETRY_AFTER, MAX_RETRY_DELAY, RETRY_JITTER
from mtpgo_client._retry import parse_retry_after, retry_delay

from mtpgo.service.wire_examples import EXAMPLE_REQUEST, EXAMPLE_RESPONSE

SCENE: dict[str, Any] = EXAMPLE_REQUEST["scenes"][0]
OK = Answer(200, EXAMPLE_RESPONSE)
FULL = Answer(503, {"code": "queue_full", "message": "queue full", "errors": []}, {"Retry-After": "1"})


def _client(url: str, **kwargs: Any) -> tuple[Client, list[float]]:
    waits: list[float] = []
    client = Client(url, **kwargs)
    client._sleep = waits.append
    return client, waits


def test_503_with_retry_after_is_retried_after_the_servers_wait() -> None:
    with scripted_server(FULL, FULL, OK) as server:
        client, waits = _client(server.url, max_retries=2)
        response = client.predict(SCENE, model="round/2xi-rk4")
    assert response.scenes[0].model == "round/2xi-rk4"
    assert waits == [1.0, 1.0]
    assert [r.path for r in server.requests] == ["/predict"] * 3
    assert server.requests[0].body == server.requests[2].body  # the same request, sent again


def test_503_after_the_last_retry_raises_with_retry_after() -> None:
    with scripted_server(FULL) as server:
        client, waits = _client(server.url, max_retries=2)
        with pytest.raises(ServiceUnavailableError) as info:
            client.predict(SCENE)
    assert len(server.requests) == 3 and len(waits) == 2
    assert info.value.retry_after == 1.0 and info.value.code == "queue_full" and info.value.status_code == 503


@pytest.mark.parametrize(("status", "error"), [(500, InternalServerError), (429, RateLimitError)])
def test_backoff_without_retry_after_doubles_with_jitter(status: int, error: type[Exception]) -> None:
    with scripted_server(Answer(status, {"code": "x", "message": "y"})) as server:
        client, waits = _client(server.url, max_retries=4)
        with pytest.raises(error):
            client.models()
    assert len(server.requests) == 5
    for n, wait in enumerate(waits):
        nominal = min(INITIAL_RETRY_DELAY * 2**n, MAX_RETRY_DELAY)
        assert nominal * (1 - RETRY_JITTER) <= wait <= nominal


def test_client_errors_are_not_retried() -> None:
    body = {
        "code": "validation_error",
        "message": "bad",
        "errors": [{"path": "scenes[0]", "message": "m", "type": "t"}],
    }
    with scripted_server(Answer(422, body)) as server:
        client, waits = _client(server.url, max_retries=3)
        with pytest.raises(UnprocessableEntityError):
            client.predict(SCENE)
    assert len(server.requests) == 1 and waits == []


def test_dropped_connection_is_retried() -> None:
    with scripted_server(Answer(drop=True), OK) as server:
        client, waits = _client(server.url, max_retries=1)
        assert client.predict(SCENE).scenes[0].id == "roundabout-1"
    assert len(server.requests) == 2 and len(waits) == 1


def test_refused_connection_raises_after_the_retries() -> None:
    client, waits = _client(f"http://127.0.0.1:{closed_port()}", max_retries=2)
    with pytest.raises(APIConnectionError) as info:
        client.health()
    assert not isinstance(info.value, APITimeoutError)
    assert len(waits) == 2 and info.value.request.url.path == "/health/live"


def test_timeout_raises_api_timeout_error() -> None:
    with scripted_server(Answer(200, EXAMPLE_RESPONSE, delay_s=2.0)) as server:
        client, waits = _client(server.url, timeout=0.2, max_retries=0)
        with pytest.raises(APITimeoutError):
            client.predict(SCENE)
    assert waits == []


def test_timeout_is_retried_and_per_call_timeout_overrides() -> None:
    with scripted_server(Answer(200, EXAMPLE_RESPONSE, delay_s=2.0), OK) as server:
        client, waits = _client(server.url, timeout=30.0, max_retries=1)
        assert client.predict(SCENE, timeout=0.2).scenes
    assert len(server.requests) == 2 and len(waits) == 1


def test_async_client_retries_the_same_way() -> None:
    async def run(url: str) -> tuple[list[float], str]:
        waits: list[float] = []

        async def record(seconds: float) -> None:
            waits.append(seconds)

        async with AsyncClient(url, max_retries=2) as client:
            client._sleep = record
            response = await client.predict(SCENE)
        return waits, response.scenes[0].backend

    with scripted_server(FULL, Answer(drop=True), OK) as server:
        waits, backend = asyncio.run(run(server.url))
    assert backend == "onnx" and waits[0] == 1.0 and len(waits) == 2 and len(server.requests) == 3


def test_async_client_raises_the_status_error() -> None:
    async def run(url: str) -> None:
        async with AsyncClient(url, max_retries=0) as client:
            await client.model("round/none-rk4")

    with scripted_server(FULL) as server, pytest.raises(ServiceUnavailableError):
        asyncio.run(run(server.url))


# ------------------------------------------------------------------------------------- retry policy


def test_retry_after_forms() -> None:
    assert parse_retry_after({"Retry-After": "3"}) == 3.0
    assert parse_retry_after({"retry-after-ms": "250", "Retry-After": "3"}) == 0.25
    assert (
        parse_retry_after({"Retry-After": "Wed, 21 Oct 2015 07:28:10 GMT"}, now=lambda: 1445412480.0) == 10.0
    )
    assert parse_retry_after({"Retry-After": "-5"}) == 0.0
    assert parse_retry_after({"Retry-After": "soon"}) is None
    assert parse_retry_after({}) is None


def test_retry_delay_honours_retry_after_up_to_its_cap() -> None:
    assert retry_delay(3, {"Retry-After": "2"}) == 2.0
    assert retry_delay(0, {"Retry-After": "0"}) == 0.0
    too_long = {"Retry-After": str(MAX_RETRY_AFTER + 1)}
    assert retry_delay(0, too_long, rand=lambda: 0.0) == INITIAL_RETRY_DELAY
    assert retry_delay(30, None, rand=lambda: 0.0) == MAX_RETRY_DELAY
    assert retry_delay(1, None, rand=lambda: 1.0) == 2 * INITIAL_RETRY_DELAY * (1 - RETRY_JITTER)
