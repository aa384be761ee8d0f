"""The HTTP server around the app: uvicorn with every connection limit set (docs/service-limits.md).

uvicorn bounds the request head's size (``h11_max_incomplete_event_size``), idle kept-alive
connections (``timeout_keep_alive``), concurrency (``limit_concurrency``: 503 beyond it) and the listen
backlog, but never drops a client that sends its head or body slowly (slowloris) or stops half-way.
:class:`GuardedH11Protocol` adds those two timers: the head of every request must be complete within
``header_timeout_s`` of the connection's start (or of the previous answer), the body within
``body_timeout_s`` of the head; otherwise the server answers 408 and closes the connection.
"""

from __future__ import annotations

import asyncio
import logging
import resource
from typing import Any, Final, Literal

import uvicorn
from fastapi import FastAPI
from typing_extensions import override
from uvicorn.protocols.http.h11_impl import H11Protocol

from mtpgo.service.settings import Settings

__all__ = ["GuardedH11Protocol", "guarded_protocol", "raise_open_file_limit", "uvicorn_config"]

log = logging.getLogger(__name__)
HEAD_TOO_LARGE: Final[bytes] = (
    b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-type: text/plain\r\n"
    b"content-length: 25\r\nconnection: close\r\n\r\nrequest head is too large\n"
)
TIMEOUT_ANSWER: Final[bytes] = (
    b"HTTP/1.1 408 Request Timeout\r\ncontent-type: text/plain\r\ncontent-length: 16\r\n"
    b"connection: close\r\n\r\nrequest timeout\n"
)


class GuardedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol with a deadline on each request's head and body."""

    header_timeout_s: float = 10.0
    body_timeout_s: float = 30.0
    max_header_bytes: int = 16 * 1024

    @override
    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        self._guard: asyncio.TimerHandle | None = None
        super().connection_made(transport)
        self._arm(self.header_timeout_s, "head")

    def _arm(self, delay: float, phase: Literal["head", "body"]) -> None:
        self._disarm()
        self._guard = self.loop.call_later(delay, self._expire, phase)

    def _disarm(self) -> None:
        if self._guard is not None:
            self._guard.cancel()
            self._guard = None

    @override
    def handle_events(self) -> None:
        before = self.cycle
        super().handle_events()
        cycle = self.cycle
        if cycle is None:
            return
        if cycle is not before:  # a new request head arrived: now its body has to
            if self._head_bytes(cycle.scope) > self.max_header_bytes:
                self._refuse(cycle, HEAD_TOO_LARGE)
            elif cycle.more_body:
                self._arm(self.body_timeout_s, "body")
            else:
                self._disarm()
        elif not cycle.more_body and not cycle.response_complete:
            self._disarm()

    @override
    def on_response_complete(self) -> None:
        super().on_response_complete()
        cycle = self.cycle
        if not self.transport.is_closing() and (cycle is None or cycle.response_complete):
            self._arm(self.timeout_keep_alive + self.header_timeout_s, "head")

    @override
    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    @staticmethod
    def _head_bytes(scope: Any) -> int:
        """Size of a request head as sent: request line and ``name: value`` lines."""
        line = len(scope["raw_path"]) + len(scope["query_string"]) + len(scope["method"]) + 12
        return line + sum(len(k) + len(v) + 4 for k, v in scope["headers"])

    def _refuse(self, cycle: Any, answer: bytes) -> None:
        """Answer ``answer`` (a complete raw response) instead of the app, and close."""
        self._disarm()
        self.transport.write(answer)
        cycle.disconnected = True  # whatever the app sends is dropped; its receive() is a disconnect
        cycle.message_event.set()
        self.transport.close()

    def _expire(self, phase: str) -> None:
        self._guard = None
        if self.transport.is_closing():
            return
        cycle = self.cycle
        started = cycle is not None and phase == "body" and cycle.response_started
        if not started:
            self.transport.write(TIMEOUT_ANSWER)
        if cycle is not None and phase == "body":
            cycle.disconnected = True  # the app's next receive() is a disconnect, its answer is dropped
            cycle.message_event.set()
        log.info("closing a connection: request %s not received in time", phase)
        self.transport.close()


def guarded_protocol(settings: Settings) -> type[GuardedH11Protocol]:
    """:class:`GuardedH11Protocol` with the settings' timeouts."""
    attrs = {
        "header_timeout_s": settings.header_timeout_s,
        "body_timeout_s": settings.body_timeout_s,
        "max_header_bytes": settings.max_header_bytes,
    }
    return type("ConfiguredH11Protocol", (GuardedH11Protocol,), attrs)


def raise_open_file_limit(wanted: int) -> int:
    """Raise the soft open-file limit toward ``wanted`` (up to the hard limit); returns the new one."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    target = wanted if hard == resource.RLIM_INFINITY else min(wanted, hard)
    if soft != resource.RLIM_INFINITY and soft < target:
        resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
        return target
    return soft


def uvicorn_config(app: FastAPI, settings: Settings, **options: Any) -> uvicorn.Config:
    """A uvicorn config for ``app`` with the settings' HTTP limits and no ``server`` header.

    ``options``: further :class:`uvicorn.Config` arguments (host, port, log_level, ...).
    """
    return uvicorn.Config(
        app,
        http=guarded_protocol(settings),
        h11_max_incomplete_event_size=settings.max_header_bytes,
        timeout_keep_alive=settings.keep_alive_s,
        limit_concurrency=settings.limit_concurrency,
        backlog=settings.backlog,
        server_header=False,
        **options,
    )
