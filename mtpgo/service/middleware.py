"""Pure ASGI middleware: request metrics, and the request-body limit (413 with an error body)."""

from __future__ import annotations

import time

from starlette.exceptions import HTTPException
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from mtpgo.service.metrics import ServiceMetrics
from mtpgo.service.schemas import ErrorResponse

__all__ = ["ARRIVED_KEY", "BodyLimitMiddleware", "RequestMetricsMiddleware"]

ARRIVED_KEY = "mtpgo.arrived"  # scope key: time.perf_counter() when the request arrived


class RequestMetricsMiddleware:
    """Count every HTTP request by route template, method and status, and time it.

    Args:
        app: the wrapped ASGI app.
        metrics: the app's metrics.
    """

    def __init__(self, app: ASGIApp, metrics: ServiceMetrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        scope[ARRIVED_KEY] = start = time.perf_counter()
        status = 500

        async def send_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, send_status)
        finally:
            route = getattr(scope.get("route"), "path", "unmatched")
            self.metrics.requests.labels(route, scope["method"], str(status)).inc()
            self.metrics.request_seconds.labels(route).observe(time.perf_counter() - start)


class BodyLimitMiddleware:
    """Answer 413 for request bodies over ``max_bytes``.

    A declared ``Content-Length`` over the limit is refused before the body is read; a streamed body
    is counted as it arrives and refused (through the app's HTTP error handler) once over the limit.

    Args:
        app: the wrapped ASGI app.
        max_bytes: largest accepted body.
    """

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    def _message(self, size: int | str) -> str:
        return f"request body of {size} bytes is over the limit of {self.max_bytes} bytes"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        declared = headers.get(b"content-length", b"").decode("latin-1")
        if declared.isdigit() and int(declared) > self.max_bytes:
            body = ErrorResponse(code="payload_too_large", message=self._message(declared))
            await JSONResponse(body.model_dump(), status_code=413)(scope, receive, send)
            return
        received = 0

        async def counted() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise HTTPException(413, self._message(f"more than {received}"))
            return message

        await self.app(scope, counted, send)
