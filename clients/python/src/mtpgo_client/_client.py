"""``Client`` and ``AsyncClient``: the service's endpoints as typed methods, with retries.

Both retry a call after a connection error, a timeout, a 429 or a 5xx, up to ``max_retries`` more
times, waiting the server's ``Retry-After`` or an exponential backoff with jitter (``_retry.py``).
Every endpoint is idempotent (``POST /predict`` included: a prediction has no side effects), so a
retry never does anything twice that matters.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable, Mapping, Sequence
from types import TracebackType
from typing import Any, Self

import httpx

from mtpgo_client._base_client import BaseClient, ModelT, SceneLike, Timeout
from mtpgo_client._constants import DEFAULT_MAX_RETRIES, DEFAULT_TIMEOUT
from mtpgo_client._exceptions import APIConnectionError, APITimeoutError
from mtpgo_client.types import AgentId, HealthStatus, ModelInfo, ModelList, PredictResponse

__all__ = ["AsyncClient", "Client"]

_READY_POLL_S = 0.25


def _not_ready(url: str, timeout: float, last: str) -> APITimeoutError:
    """The error of a wait for readiness that timed out, with what the service said last."""
    return APITimeoutError(httpx.Request("GET", url), f"service not ready after {timeout} s: {last}")


_NOT_READY = frozenset({503})  # /health/ready answers 503 with a HealthStatus body until ready


class Client(BaseClient):
    """Synchronous client of the mtpgo service.

    Args:
        base_url: root URL of the service; default ``$MTPGO_BASE_URL``, else ``http://127.0.0.1:8000``.
        timeout: seconds (or an ``httpx.Timeout``) per attempt; ``None`` waits forever.
        max_retries: further attempts after a connection error, a timeout, a 429 or a 5xx (0: none).
        headers: extra headers sent with every request.
        http_client: an ``httpx.Client`` to send with (its transport, proxies, limits); closed by
            :meth:`close` only when the client created it.

    Example::

        with Client("http://127.0.0.1:8000") as client:
            response = client.predict(scene, model="round/2xi-heun")
            means = response.scenes[0].agent(7).means()   # (M, 25, 2)
    """

    def __init__(
        self,
        base_url: str | httpx.URL | None = None,
        *,
        timeout: Timeout = DEFAULT_TIMEOUT,
        max_retries: int = DEFAULT_MAX_RETRIES,
        headers: Mapping[str, str] | None = None,
        http_client: httpx.Client | None = None,
    ) -> None:
        super().__init__(base_url, timeout, max_retries, headers)
        self._owns_http = http_client is None
        self._http = http_client if http_client is not None else httpx.Client(timeout=timeout)
        self._sleep: Callable[[float], None] = time.sleep

    def predict(
        self,
        scenes: SceneLike | Sequence[SceneLike],
        *,
        model: str | None = None,
        agents: Sequence[AgentId] | None = None,
        components: int | None = None,
        covariances: bool = True,
        decimals: int = 6,
        calibrated: bool = True,
        timeout: Timeout | None = None,
    ) -> PredictResponse:
        """Predict every agent's next 5 s: one mixture per agent, in the scene's own frame.

        Args:
            scenes: a :class:`~mtpgo_client.SceneInput` (or its JSON dict), or a list of them.
            model: model id (``GET /models``); default: the service's default per road type.
            agents: ids of the agents to return (default: all).
            components: return only the k largest-weight components, renormalised (default: all).
            covariances: include the 25 x 2 x 2 covariances.
            decimals: decimal places of the returned numbers.
            calibrated: apply the model's post-hoc calibration (False: the raw mixture, same means).
            timeout: this call's timeout instead of the client's.
        """
        body = self._predict_body(scenes, model, agents, components, covariances, decimals, calibrated)
        return self._request("POST", "/predict", PredictResponse, json=body, timeout=timeout)

    def models(self) -> ModelList:
        """Every loaded model, the default per road type, and the checkpoints that failed to load."""
        return self._request("GET", "/models", ModelList)

    def model(self, model_id: str) -> ModelInfo:
        """One loaded model, e.g. ``client.model("round/2xi-heun")``; :class:`NotFoundError` if unknown."""
        return self._request("GET", self._model_path(model_id), ModelInfo)

    def health(self) -> HealthStatus:
        """Liveness (``/health/live``): the process answers; ``ready`` tells whether models are loaded."""
        return self._request("GET", "/health/live", HealthStatus)

    def ready(self) -> HealthStatus:
        """Readiness (``/health/ready``); a not-ready service gives ``ready=False`` (not an exception)."""
        return self._request("GET", "/health/ready", HealthStatus, accept=_NOT_READY)

    def wait_until_ready(self, timeout: float = 60.0) -> HealthStatus:
        """Poll :meth:`ready` (through connection errors) until the service is ready.

        Raises:
            APITimeoutError: not ready within ``timeout`` seconds.
        """
        deadline = time.monotonic() + timeout
        last = "no answer"
        while True:
            try:
                status = self.ready()
                if status.ready:
                    return status
                last = status.reason or "not ready"
            except APIConnectionError as exc:
                last = f"no connection ({exc})"
            if time.monotonic() >= deadline:
                raise _not_ready(self._url("/health/ready"), timeout, last)
            self._sleep(_READY_POLL_S)

    def _request(
        self,
        method: str,
        path: str,
        cast_to: type[ModelT],
        *,
        json: Any = None,
        timeout: Timeout | None = None,
        accept: frozenset[int] = frozenset(),
    ) -> ModelT:
        request = self._build(self._http, method, path, json, self.timeout if timeout is None else timeout)
        attempt = 0
        while True:
            try:
                response = self._http.send(request)
            except httpx.TimeoutException as exc:
                wait = self._retry_wait(attempt, request, None, "timeout")
                if wait is None:
                    raise APITimeoutError(request) from exc
            except httpx.TransportError as exc:
                wait = self._retry_wait(attempt, request, None, type(exc).__name__)
                if wait is None:
                    raise APIConnectionError(request, f"Connection error: {exc}") from exc
            else:
                if response.is_success or response.status_code in accept:
                    return self._parse(response, cast_to, accept)
                wait = self._retry_wait(attempt, request, response, f"status {response.status_code}")
                if wait is None:
                    return self._parse(response, cast_to, accept)
            self._sleep(wait)
            attempt += 1

    def close(self) -> None:
        """Close the connection pool (when the client created it)."""
        if self._owns_http:
            self._http.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class AsyncClient(BaseClient):
    """Asynchronous client of the mtpgo service: the same methods as :class:`Client`, awaited.

    Args:
        base_url: root URL of the service; default ``$MTPGO_BASE_URL``, else ``http://127.0.0.1:8000``.
        timeout: seconds (or an ``httpx.Timeout``) per attempt; ``None`` waits forever.
        max_retries: further attempts after a connection error, a timeout, a 429 or a 5xx (0: none).
        headers: extra headers sent with every request.
        http_client: an ``httpx.AsyncClient`` to send with; closed by :meth:`close` only when the
            client created it.

    Example::

        async with AsyncClient() as client:
            responses = await asyncio.gather(*(client.predict(s) for s in scenes))
    """

    def __init__(
        self,
        base_url: str | httpx.URL | None = None,
        *,
        timeout: Timeout = DEFAULT_TIMEOUT,
        max_retries: int = DEFAULT_MAX_RETRIES,
        headers: Mapping[str, str] | None = None,
        http_client: httpx.AsyncClient | None = None,
    ) -> None:
        super().__init__(base_url, timeout, max_retries, headers)
        self._owns_http = http_client is None
        self._http = http_client if http_client is not None else httpx.AsyncClient(timeout=timeout)
        self._sleep: Callable[[float], Awaitable[None]] = asyncio.sleep

    async def predict(
        self,
        scenes: SceneLike | Sequence[SceneLike],
        *,
        model: str | None = None,
        agents: Sequence[AgentId] | None = None,
        components: int | None = None,
        covariances: bool = True,
        decimals: int = 6,
        calibrated: bool = True,
        timeout: Timeout | None = None,
    ) -> PredictResponse:
        """Predict every agent's next 5 s (see :meth:`Client.predict`)."""
        body = self._predict_body(scenes, model, agents, components, covariances, decimals, calibrated)
        return await self._request("POST", "/predict", PredictResponse, json=body, timeout=timeout)

    async def models(self) -> ModelList:
        """Every loaded model, the default per road type, and the checkpoints that failed to load."""
        return await self._request("GET", "/models", ModelList)

    async def model(self, model_id: str) -> ModelInfo:
        """One loaded model; :class:`NotFoundError` if unknown."""
        return await self._request("GET", self._model_path(model_id), ModelInfo)

    async def health(self) -> HealthStatus:
        """Liveness (``/health/live``)."""
        return await self._request("GET", "/health/live", HealthStatus)

    async def ready(self) -> HealthStatus:
        """Readiness (``/health/ready``); a not-ready service gives ``ready=False``."""
        return await self._request("GET", "/health/ready", HealthStatus, accept=_NOT_READY)

    async def wait_until_ready(self, timeout: float = 60.0) -> HealthStatus:
        """Poll :meth:`ready` until the service is ready; :class:`APITimeoutError` after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        last = "no answer"
        while True:
            try:
                status = await self.ready()
                if status.ready:
                    return status
                last = status.reason or "not ready"
            except APIConnectionError as exc:
                last = f"no connection ({exc})"
            if time.monotonic() >= deadline:
                raise _not_ready(self._url("/health/ready"), timeout, last)
            await self._sleep(_READY_POLL_S)

    async def _request(
        self,
        method: str,
        path: str,
        cast_to: type[ModelT],
        *,
        json: Any = None,
        timeout: Timeout | None = None,
        accept: frozenset[int] = frozenset(),
    ) -> ModelT:
        request = self._build(self._http, method, path, json, self.timeout if timeout is None else timeout)
        attempt = 0
        while True:
            try:
                response = await self._http.send(request)
            except httpx.TimeoutException as exc:
                wait = self._retry_wait(attempt, request, None, "timeout")
                if wait is None:
                    raise APITimeoutError(request) from exc
            except httpx.TransportError as exc:
                wait = self._retry_wait(attempt, request, None, type(exc).__name__)
                if wait is None:
                    raise APIConnectionError(request, f"Connection error: {exc}") from exc
            else:
                if response.is_success or response.status_code in accept:
                    return self._parse(response, cast_to, accept)
                wait = self._retry_wait(attempt, request, response, f"status {response.status_code}")
                if wait is None:
                    return self._parse(response, cast_to, accept)
            await self._sleep(wait)
            attempt += 1

    async def close(self) -> None:
        """Close the connection pool (when the client created it)."""
        if self._owns_http:
            await self._http.aclose()

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()
