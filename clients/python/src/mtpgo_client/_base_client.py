"""What :class:`~mtpgo_client.Client` and :class:`~mtpgo_client.AsyncClient` share.

Configuration, request bodies, the retry decision and response parsing (the I/O loops live in
``_client.py``).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping, Sequence
from typing import Any, TypeAlias, TypeVar
from urllib.parse import quote

import httpx
from pydantic import BaseModel, ValidationError

from mtpgo_client._constants import BASE_URL_ENV, DEFAULT_BASE_URL
from mtpgo_client._exceptions import APIResponseValidationError, make_status_error
from mtpgo_client._retry import retry_delay, should_retry_status
from mtpgo_client._version import __version__
from mtpgo_client.types.scene import AgentId, PredictOptions, SceneInput

__all__ = ["BaseClient", "SceneLike", "Timeout"]

log = logging.getLogger("mtpgo_client")
ModelT = TypeVar("ModelT", bound=BaseModel)
SceneLike: TypeAlias = SceneInput | Mapping[str, Any]
Timeout: TypeAlias = float | httpx.Timeout | None


def _dump(scene: SceneLike) -> Any:
    if isinstance(scene, BaseModel):
        return scene.model_dump(mode="json", by_alias=True, exclude_none=True)
    return dict(scene)


class BaseClient:
    """Configuration and the parts of a call that do no I/O.

    Args:
        base_url: root URL of the service; default ``$MTPGO_BASE_URL``, else ``http://127.0.0.1:8000``.
        timeout: seconds (or an ``httpx.Timeout``) per attempt; ``None`` waits forever.
        max_retries: further attempts after a connection error, a timeout, a 429 or a 5xx.
        headers: extra headers sent with every request.
    """

    def __init__(
        self,
        base_url: str | httpx.URL | None,
        timeout: Timeout,
        max_retries: int,
        headers: Mapping[str, str] | None,
    ) -> None:
        if base_url is None:
            base_url = os.environ.get(BASE_URL_ENV) or DEFAULT_BASE_URL
        if max_retries < 0:
            raise ValueError(f"max_retries must be >= 0, got {max_retries}")
        self.base_url = str(base_url).rstrip("/")
        self.timeout = timeout
        self.max_retries = max_retries
        self.headers = {"User-Agent": f"mtpgo-client/{__version__}", "Accept": "application/json"}
        self.headers.update(headers or {})

    def __repr__(self) -> str:
        return f"{type(self).__name__}(base_url={self.base_url!r}, max_retries={self.max_retries})"

    def _url(self, path: str) -> str:
        return self.base_url + path

    @staticmethod
    def _model_path(model_id: str) -> str:
        return "/models/" + quote(model_id, safe="/")

    @staticmethod
    def _predict_body(
        scenes: SceneLike | Sequence[SceneLike],
        model: str | None,
        agents: Sequence[AgentId] | None,
        components: int | None,
        covariances: bool,
        decimals: int,
        calibrated: bool = True,
    ) -> dict[str, Any]:
        """The JSON body of ``POST /predict``.

        Options are validated here, scenes given as dicts by the service (which answers 422 with the
        offending field's path).
        """
        items = [scenes] if isinstance(scenes, SceneInput | Mapping) else list(scenes)
        options = PredictOptions(
            agents=list(agents) if agents is not None else None,
            components=components,
            covariances=covariances,
            decimals=decimals,
            calibrated=calibrated,
        )
        body: dict[str, Any] = {
            "scenes": [_dump(s) for s in items],
            "options": options.model_dump(mode="json", exclude_none=True),
        }
        if model is not None:
            body["model"] = model
        return body

    def _build(
        self, http: httpx.Client | httpx.AsyncClient, method: str, path: str, json: Any, timeout: Timeout
    ) -> httpx.Request:
        return http.build_request(method, self._url(path), json=json, headers=self.headers, timeout=timeout)

    def _retry_wait(
        self, attempt: int, request: httpx.Request, response: httpx.Response | None, why: str
    ) -> float | None:
        """Seconds to wait before the next attempt, or ``None`` when the call should fail now."""
        if attempt >= self.max_retries:
            return None
        if response is not None and not should_retry_status(response.status_code):
            return None
        wait = retry_delay(attempt, response.headers if response is not None else None)
        log.info(
            "%s %s failed (%s); retry %d of %d in %.2f s",
            request.method,
            request.url,
            why,
            attempt + 1,
            self.max_retries,
            wait,
        )
        return wait

    @staticmethod
    def _parse(response: httpx.Response, cast_to: type[ModelT], accept: frozenset[int]) -> ModelT:
        """The typed body of a successful (or accepted) answer; raises the status's exception otherwise."""
        if not (response.is_success or response.status_code in accept):
            raise make_status_error(response)
        try:
            body = response.json()
        except ValueError as exc:
            raise APIResponseValidationError(response, response.text, f"not JSON ({exc})") from exc
        try:
            return cast_to.model_validate(body)
        except ValidationError as exc:
            raise APIResponseValidationError(response, body, str(exc)) from exc
