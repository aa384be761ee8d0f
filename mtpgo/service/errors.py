"""Domain errors of the service and their HTTP mapping: the one place where errors become status codes.

Every error answer has the body :class:`~mtpgo.service.schemas.ErrorResponse`: a ``code``, a
``message`` and, for bad input, one :class:`~mtpgo.service.schemas.ErrorDetail` per offending field
with its JSON path (``scenes[0].agents[2].history[4].t``).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterable, Sequence
from typing import Any, ClassVar

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from mtpgo.service.schemas import ROAD_TYPES, ErrorDetail, ErrorResponse

__all__ = [
    "DeadlineExceeded",
    "InferenceFailed",
    "InvalidInput",
    "ModelNotFound",
    "ModelUnavailable",
    "NonFinitePrediction",
    "PayloadTooLarge",
    "QueueFull",
    "ServiceError",
    "SolverGaveUp",
    "format_path",
    "install_error_handlers",
]

log = logging.getLogger(__name__)
Loc = Sequence[str | int]
_UNION_MEMBERS = frozenset({"int", "str"})  # pydantic's loc entries for the members of `int | str`


def format_path(loc: Loc) -> str:
    """A pydantic/FastAPI ``loc`` as a JSON path: ``("body", "scenes", 0, "t")`` -> ``scenes[0].t``.

    The ``body`` prefix and pydantic's union-member entries (``int``/``str`` of an ``int | str`` field,
    the tag of the discriminated ``road`` union) are dropped.
    """
    parts: list[str] = []
    items = list(loc)
    if items and items[0] == "body":
        items = items[1:]
    for i, item in enumerate(items):
        if isinstance(item, int):
            parts.append(f"[{item}]")
            continue
        if item in _UNION_MEMBERS or (item in ROAD_TYPES and i > 0 and items[i - 1] == "road"):
            continue
        parts.append(f".{item}" if parts else item)
    return "".join(parts) or "$"


def detail(loc: Loc, message: str, kind: str) -> ErrorDetail:
    """One :class:`ErrorDetail` at ``loc`` (path parts as in :func:`format_path`)."""
    return ErrorDetail(path=format_path(loc), message=message, type=kind)


class ServiceError(Exception):
    """Base of the domain errors: ``status`` and ``code`` select the HTTP answer."""

    status: ClassVar[int] = 500
    code: ClassVar[str] = "internal_error"

    def __init__(
        self, message: str, errors: Iterable[ErrorDetail] = (), headers: dict[str, str] | None = None
    ) -> None:
        super().__init__(message)
        self.message = message
        self.errors = list(errors)
        self.headers = headers or {}

    def response(self) -> JSONResponse:
        """The HTTP answer for this error."""
        body = ErrorResponse(code=self.code, message=self.message, errors=self.errors)
        return JSONResponse(body.model_dump(), status_code=self.status, headers=self.headers)


class InvalidInput(ServiceError):
    """The request is well-formed JSON but describes something the models cannot take (422)."""

    status = 422
    code = "validation_error"


class PayloadTooLarge(ServiceError):
    """The body, or a scene in it, is over the configured limits (413)."""

    status = 413
    code = "payload_too_large"


class ModelNotFound(ServiceError):
    """No loaded model has that id (404)."""

    status = 404
    code = "model_not_found"


class ModelUnavailable(ServiceError):
    """No model can serve the request right now: none loaded for the road type, or not ready (503)."""

    status = 503
    code = "model_unavailable"


class QueueFull(ServiceError):
    """The model's queue is full; the client should retry after ``Retry-After`` seconds (503)."""

    status = 503
    code = "queue_full"

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message, headers={"Retry-After": str(retry_after_s)})


class DeadlineExceeded(ServiceError):
    """The request waited past its deadline before or during inference (504)."""

    status = 504
    code = "deadline_exceeded"


class InferenceFailed(ServiceError):
    """The batch this request ran in raised; the error is logged with its traceback (500)."""

    status = 500
    code = "inference_failed"


class NonFinitePrediction(InferenceFailed):
    """The model answered NaN or infinity for valid input: a fault of the model, logged and counted."""

    code = "non_finite_prediction"


class SolverGaveUp(ServiceError):
    """The model's adaptive solver went past its evaluation budget on these scenes (422).

    Their histories are too erratic to integrate (the inference thread goes on with other work).
    """

    status = 422
    code = "solver_gave_up"


def _merge(details: Iterable[ErrorDetail]) -> list[ErrorDetail]:
    """One detail per path (pydantic reports each member of a failed union separately)."""
    merged: dict[str, ErrorDetail] = {}
    for d in details:
        if d.path in merged:
            first = merged[d.path]
            merged[d.path] = ErrorDetail(
                path=d.path, message=f"{first.message}; or {d.message}", type=first.type
            )
        else:
            merged[d.path] = d
    return list(merged.values())


def _detail_of(error: Any) -> ErrorDetail:
    kind = str(error.get("type", "invalid"))
    if kind == "json_invalid":  # loc is ("body", character position)
        loc = list(error.get("loc", ()))
        where = f" at character {loc[-1]}" if loc and isinstance(loc[-1], int) else ""
        reason = (error.get("ctx") or {}).get("error", "")
        message = f"body is not valid JSON{where}" + (f": {reason}" if reason else "")
        return ErrorDetail(path="$", message=message, type=kind)
    return detail(error.get("loc", ()), str(error.get("msg", "invalid")), kind)


def validation_details(errors: Sequence[Any]) -> list[ErrorDetail]:
    """Pydantic/FastAPI error dicts -> :class:`ErrorDetail` list with JSON paths."""
    return _merge(_detail_of(e) for e in errors)


class _RateLimitedLog:
    """At most one log line per error code and ``interval_s``; the next line says how many were left out."""

    def __init__(self, interval_s: float = 1.0) -> None:
        self.interval_s = interval_s
        self._last: dict[str, float] = {}
        self._left_out: dict[str, int] = {}

    def warning(self, code: str, message: str, *args: object) -> None:
        now = time.monotonic()
        if now - self._last.get(code, -math.inf) < self.interval_s:
            self._left_out[code] = self._left_out.get(code, 0) + 1
            return
        self._last[code] = now
        left_out = self._left_out.pop(code, 0)
        suffix = f" ({left_out} more {code} answers not logged)" if left_out else ""
        log.warning(message + suffix, *args)


_error_log = _RateLimitedLog()


async def _on_service_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ServiceError)
    if exc.status >= 500:
        metrics = getattr(request.app.state, "metrics", None)
        if metrics is not None:
            metrics.errors.labels(exc.code).inc()
        args = (request.method, request.url.path, exc.status, exc.code, exc.message)
        _error_log.warning(exc.code, "%s %s -> %d %s: %s", *args)
    return exc.response()


async def _on_validation_error(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    details = validation_details(exc.errors())
    summary = "; ".join(f"{d.path}: {d.message}" for d in details[:3])
    return InvalidInput(f"invalid request: {summary}", details).response()


async def _on_http_error(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    codes = {400: "bad_request", 404: "not_found", 405: "method_not_allowed", 413: "payload_too_large"}
    body = ErrorResponse(code=codes.get(exc.status_code, "http_error"), message=str(exc.detail))
    return JSONResponse(body.model_dump(), status_code=exc.status_code, headers=exc.headers)


async def _on_unexpected(request: Request, exc: Exception) -> JSONResponse:
    log.exception("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
    body = ErrorResponse(code="internal_error", message=f"internal error: {type(exc).__name__}")
    return JSONResponse(body.model_dump(), status_code=500)


def install_error_handlers(app: FastAPI) -> None:
    """Register the handlers that turn every error into an :class:`ErrorResponse`."""
    app.add_exception_handler(ServiceError, _on_service_error)
    app.add_exception_handler(RequestValidationError, _on_validation_error)
    app.add_exception_handler(StarletteHTTPException, _on_http_error)
    app.add_exception_handler(Exception, _on_unexpected)
