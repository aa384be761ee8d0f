"""Get predictions for a scene file: from a running service, or from the service app run in-process.

Both paths post the same ``/predict`` body (the scene file without its ``viewer`` extras, one request per
model), so a plot made here shows exactly what the service answers.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any, Protocol

import httpx

from mtpgo.viz.scenefile import split_request

__all__ = ["PredictionError", "predict_with_models", "request_body"]

log = logging.getLogger(__name__)


class PredictionError(RuntimeError):
    """The service answered a prediction with an error status (the message holds its body)."""


class _Poster(Protocol):
    def post(self, url: str, *, json: Any) -> httpx.Response: ...


def request_body(
    doc: Mapping[str, Any], model: str | None, options: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """The ``/predict`` body for ``model`` of a scene file: ``viewer`` extras stripped, covariances on."""
    body, _ = split_request(doc)
    body["model"] = model
    body["options"] = {**body.get("options", {}), "covariances": True, **(options or {})}
    return body


def _post_all(
    client: _Poster, doc: Mapping[str, Any], models: Sequence[str | None], options: Any
) -> list[Any]:
    out = []
    for model in models:
        response = client.post("/predict", json=request_body(doc, model, options))
        if response.status_code != 200:
            raise PredictionError(
                f"/predict with model {model!r}: HTTP {response.status_code}: {response.text}"
            )
        out.append(response.json())
    return out


def _wait_ready(client: Any, timeout: float) -> None:
    """Poll ``/health/ready`` until the models are loaded (the lifespan loads them in the background)."""
    deadline = time.monotonic() + timeout
    while (r := client.get("/health/ready")).status_code != 200:
        if time.monotonic() > deadline:
            raise PredictionError(f"the in-process service is not ready after {timeout} s: {r.text}")
        time.sleep(0.05)


def _in_process(store: Path, backend: str) -> AbstractContextManager[Any]:
    from fastapi.testclient import TestClient

    from mtpgo.service.app import create_app
    from mtpgo.service.settings import Settings

    settings = Settings(model_store=store, backend=backend)  # type: ignore[arg-type]
    return TestClient(create_app(settings), base_url="http://mtpgo.local")


def predict_with_models(
    doc: Mapping[str, Any],
    models: Sequence[str | None],
    *,
    server: str | None = None,
    store: str | Path | None = None,
    backend: str = "torch",
    options: Mapping[str, Any] | None = None,
    timeout: float = 60.0,
) -> list[dict[str, Any]]:
    """One ``/predict`` response per model for a scene file.

    Args:
        doc: the scene file (``viewer`` extras are stripped before posting).
        models: model ids (``None``: the service's default for the scene's road type).
        server: base URL of a running service, e.g. ``http://127.0.0.1:8000``.
        store: model store to serve in-process instead (the service app with its lifespan, no network).
        backend: runtime preference of the in-process service (``torch`` starts fastest; ``onnx``
            exports each model's graph first).
        options: extra ``/predict`` options (``components``, ``agents``, ...).
        timeout: seconds per request to a server, or for the in-process service to load its models.

    Raises:
        ValueError: both or neither of ``server`` and ``store`` given.
        PredictionError: an error answer.
    """
    if (server is None) == (store is None):
        raise ValueError("give exactly one of server (a URL) or store (a model store folder)")
    if server is not None:
        with httpx.Client(base_url=server, timeout=timeout) as client:
            return _post_all(client, doc, models, options)
    log.info("serving the model store %s in-process (backend %s)", store, backend)
    with _in_process(Path(str(store)), backend) as client:
        _wait_ready(client, timeout)
        return _post_all(client, doc, models, options)
