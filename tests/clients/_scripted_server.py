"""A real HTTP server on loopback that answers from a script: the client's retry and timeout tests.

Each request takes the next :class:`Answer` of the script (the last one repeats); an answer can wait
before replying (timeouts) or close the connection without a reply (connection errors). Every request
is recorded with its method, path and body.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

__all__ = ["Answer", "Recorded", "ScriptedServer", "closed_port", "scripted_server"]


@dataclass(frozen=True)
class Answer:
    """One scripted reply: ``status`` with a JSON ``body`` and ``headers``, after ``delay_s``; ``drop``
    closes the connection without replying."""

    status: int = 200
    body: Any = None
    headers: dict[str, str] = field(default_factory=dict)
    delay_s: float = 0.0
    drop: bool = False


@dataclass(frozen=True)
class Recorded:
    method: str
    path: str
    body: Any


class ScriptedServer:
    """The running server: its ``url``, the remaining ``script`` and the ``requests`` it received."""

    def __init__(self, script: list[Answer]) -> None:
        self.script = list(script)
        self.requests: list[Recorded] = []
        self._lock = threading.Lock()
        self._http = ThreadingHTTPServer(("127.0.0.1", 0), _handler(self))
        self._http.daemon_threads = True
        self.url = f"http://127.0.0.1:{self._http.server_address[1]}"
        self._thread = threading.Thread(target=self._http.serve_forever, args=(0.02,), daemon=True)

    def next_answer(self, method: str, path: str, body: Any) -> Answer:
        with self._lock:
            self.requests.append(Recorded(method, path, body))
            return self.script.pop(0) if len(self.script) > 1 else self.script[0]


def _handler(server: ScriptedServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def _answer(self) -> None:
            length = int(self.headers.get("Content-Length") or 0)
            raw = self.rfile.read(length) if length else b""
            answer = server.next_answer(self.command, self.path, json.loads(raw) if raw else None)
            time.sleep(answer.delay_s)
            if answer.drop:
                self.close_connection = True
                self.connection.shutdown(socket.SHUT_RDWR)
                return
            payload = json.dumps(answer.body).encode()
            try:
                self.send_response(answer.status)
                for key, value in {"Content-Type": "application/json", **answer.headers}.items():
                    self.send_header(key, value)
                self.send_header("Content-Length", str(len(payload)))
                self.end_headers()
                self.wfile.write(payload)
            except OSError:  # the client gave up (timeout) and closed its end
                self.close_connection = True

        do_GET = do_POST = _answer

        def log_message(self, format: str, *args: Any) -> None:  # quiet test output
            pass

    return Handler


@contextmanager
def scripted_server(*script: Answer) -> Iterator[ScriptedServer]:
    """Run a :class:`ScriptedServer` for the duration of the block."""
    server = ScriptedServer(list(script))
    server._thread.start()
    try:
        yield server
    finally:
        server._http.shutdown()
        server._http.server_close()


def closed_port() -> int:
    """A loopback port nothing listens on (bound, then released)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
    return port
