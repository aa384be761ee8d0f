"""Pure ASGI middleware.

Request metrics, the request-body limit (413 with an error body), and HEAD and OPTIONS for every route.
"""

from __future__ import annotations

import time
from typing import Any

from starlette.exceptions import HTTPException
from starlette.responses import JSONResponse, Response
from starlette.routing import Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from mtpgo.service.metrics import ServiceMetrics
from mtpgo.service.schemas import ErrorResponse

__all__ = ["ARRIVED_KEY", "BodyLimitMiddleware", "MethodsMiddleware", "RequestMetricsMiddleware"]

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
        """Pass the request on; count and time it once answered."""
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
        """Pass the request on, answering 413 once its body goes over ``max_bytes``."""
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


class MethodsMiddleware:
    """``HEAD`` and ``OPTIONS`` for every route (both were 405).

    ``HEAD`` on a ``GET`` route is that ``GET`` (the server sends no body); ``OPTIONS`` on any route
    answers 204 with ``Allow``.

    Args:
        app: the wrapped ASGI app (its ``routes`` say which methods a path allows).
        routes: the app's routes.
    """

    def __init__(self, app: ASGIApp, routes: list[Any]) -> None:
        self.app = app
        self.routes = routes

    def _leaves(self, routes: list[Any]) -> list[Any]:
        """The routes, with included routers opened (FastAPI keeps them nested)."""
        out = []
        for route in routes:
            inner = getattr(route, "original_router", None)
            out.extend(self._leaves(inner.routes) if inner is not None else [route])
        return out

    def _allowed(self, scope: Scope) -> set[str]:
        methods: set[str] = set()
        for route in self._leaves(self.routes):
            match, _ = route.matches({**scope, "method": "GET"})
            if match != Match.NONE:
                methods |= set(getattr(route, "methods", None) or ())
        return methods

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Answer ``HEAD`` and ``OPTIONS`` where the app would not; pass everything else on."""
        if scope["type"] == "http" and scope["method"] in ("HEAD", "OPTIONS"):
            allowed = self._allowed(scope)
            if scope["method"] == "OPTIONS" and allowed:
                allow = ", ".join(
                    sorted(allowed | {"HEAD", "OPTIONS"} if "GET" in allowed else allowed | {"OPTIONS"})
                )
                await Response(status_code=204, headers={"Allow": allow})(scope, receive, send)
                return
            if scope["method"] == "HEAD" and "GET" in allowed:
                await self.app({**scope, "method": "GET"}, receive, _without_body(send))
                return
        await self.app(scope, receive, send)


def _without_body(send: Send) -> Send:
    async def head_send(message: Message) -> None:
        if message["type"] == "http.response.body":
            message = {**message, "body": b""}
        await send(message)

    return head_send
