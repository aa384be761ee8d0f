"""HTTP limits under uvicorn (issue 17, item 3), with raw socket clients against a real server on
loopback: oversized heads, slowloris heads, half-sent bodies, idle kept-alive connections, the
concurrency limit, and no ``server`` header."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest
import uvicorn
from _service_fakes import fake_registry
from _store import free_port

from mtpgo.service.app import create_app
from mtpgo.service.deps import get_registry
from mtpgo.service.server import uvicorn_config
from mtpgo.service.settings import Settings

LIMITS: dict[str, Any] = {
    "max_header_bytes": 4096,
    "header_timeout_s": 0.5,
    "body_timeout_s": 0.5,
    "keep_alive_s": 1,
    "limit_concurrency": 4,
    "backlog": 16,
}


@contextmanager
def guarded_server(tmp: Any, **overrides: Any) -> Iterator[tuple[int, uvicorn.Config]]:
    """The app on fake models, served by uvicorn with the service's HTTP limits; yields the port."""
    settings = Settings(model_store=tmp / "no-store", **{**LIMITS, **overrides})
    app = create_app(settings)
    registry, _ = fake_registry(settings, app.state.metrics)
    app.dependency_overrides[get_registry] = lambda: registry
    registry.start()
    port = free_port()
    config = uvicorn_config(app, settings, host="127.0.0.1", port=port, log_level="warning")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert time.monotonic() < deadline and thread.is_alive(), "server did not start"
        time.sleep(0.02)
    try:
        yield port, config
    finally:
        server.should_exit = True
        thread.join(10)
        registry.stop()


def _connect(port: int) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=5)
    return sock


def _read_all(sock: socket.socket, timeout: float = 5.0) -> bytes:
    """Everything the server sends until it closes the connection (or ``timeout``)."""
    sock.settimeout(timeout)
    chunks = []
    try:
        while chunk := sock.recv(65536):
            chunks.append(chunk)
    except (TimeoutError, ConnectionResetError):
        pass
    return b"".join(chunks)


def _get(path: str = "/health/live", extra: str = "") -> bytes:
    return f"GET {path} HTTP/1.1\r\nhost: x\r\n{extra}\r\n".encode()


@pytest.fixture
def server(tmp_path: Any) -> Iterator[int]:
    with guarded_server(tmp_path) as (port, _):
        yield port


def test_no_server_header(server: int) -> None:
    with _connect(server) as sock:
        sock.sendall(_get(extra="connection: close\r\n"))
        answer = _read_all(sock)
    assert answer.startswith(b"HTTP/1.1 200") and b"\r\nserver:" not in answer.lower()


def test_oversized_head_is_refused(server: int) -> None:
    with _connect(server) as sock:
        sock.sendall(_get(extra=f"x-big: {'a' * 8192}\r\n"))
        answer = _read_all(sock)
    assert answer.startswith(b"HTTP/1.1 4"), answer[:100]


def test_slowloris_head_is_dropped(server: int) -> None:
    with _connect(server) as sock:
        sock.sendall(b"GET /health/live HTTP/1.1\r\nhost: x\r\n")
        started = time.monotonic()
        for _ in range(10):  # one header byte every 0.1 s, never the end of the head
            try:
                sock.sendall(b"x")
            except OSError:
                break
            time.sleep(0.1)
        answer = _read_all(sock)
    assert answer.startswith(b"HTTP/1.1 408"), answer[:100]
    assert time.monotonic() - started < 5


def test_half_sent_body_is_dropped(server: int) -> None:
    with _connect(server) as sock:
        sock.sendall(
            b"POST /predict HTTP/1.1\r\nhost: x\r\ncontent-type: application/json\r\n"
            b'content-length: 1000\r\n\r\n{"scenes": ['
        )
        answer = _read_all(sock)
    assert answer.startswith(b"HTTP/1.1 408"), answer[:100]


def test_idle_keep_alive_connection_is_closed(server: int) -> None:
    with _connect(server) as sock:
        sock.sendall(_get())
        time.sleep(0.2)
        first = sock.recv(65536)
        assert first.startswith(b"HTTP/1.1 200")
        rest = _read_all(sock, timeout=5)  # nothing more is sent: closed after keep_alive_s
    assert rest == b""


def test_idle_connection_that_never_sends_is_closed(server: int) -> None:
    with _connect(server) as sock:
        assert _read_all(sock, timeout=5).startswith(b"HTTP/1.1 408")


def test_concurrency_limit_answers_503(tmp_path: Any) -> None:
    with guarded_server(tmp_path, limit_concurrency=2, header_timeout_s=5.0) as (port, config):
        assert config.backlog == 16 and config.limit_concurrency == 2
        idle = [_connect(port) for _ in range(2)]
        time.sleep(0.2)
        with _connect(port) as sock:
            sock.sendall(_get(extra="connection: close\r\n"))
            answer = _read_all(sock)
        for s in idle:
            s.close()
    assert answer.startswith(b"HTTP/1.1 503"), answer[:100]


def test_kept_alive_connection_serves_many_requests(server: int) -> None:
    with _connect(server) as sock:
        for _ in range(3):
            sock.sendall(_get())
            data = b""
            while b"\r\n\r\n" not in data or not data.rstrip().endswith(b"}"):
                data += sock.recv(65536)
            assert data.startswith(b"HTTP/1.1 200")


def _post(body: bytes) -> bytes:
    head = (
        "POST /predict HTTP/1.1\r\nhost: x\r\ncontent-type: application/json\r\n"
        f"content-length: {len(body)}\r\n\r\n"
    )
    return head.encode() + body


def _response(sock: socket.socket) -> tuple[bytes, bytes]:
    """One response (head, body) from a kept-alive connection (``content-length`` bodies)."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        if not chunk:
            raise ConnectionError(f"closed after {data[:200]!r}")
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    length = next(
        int(line.split(b":", 1)[1])
        for line in head.split(b"\r\n")
        if line.lower().startswith(b"content-length:")
    )
    while len(body) < length:
        body += sock.recv(65536)
    return head, body


def test_connection_survives_a_504_or_is_closed_with_notice(
    tmp_path: Any, roundabout_body: dict[str, Any], highway_body: dict[str, Any]
) -> None:
    """After a 504 the connection serves the next request (another model: its thread is free)."""

    slow = json.loads(json.dumps(roundabout_body))
    slow["scenes"][0]["id"] = "sleep:1.0"
    limits = {"request_timeout_s": 0.3, "header_timeout_s": 5.0, "keep_alive_s": 5}
    with guarded_server(tmp_path, **limits) as (port, _), _connect(port) as sock:
        sock.sendall(_post(json.dumps(slow).encode()))
        head, _ = _response(sock)
        assert head.startswith(b"HTTP/1.1 504"), head
        if b"connection: close" in head.lower():
            return  # the server said so: a client opens a new connection
        sock.sendall(_post(json.dumps(highway_body).encode()))
        head, body = _response(sock)
    assert head.startswith(b"HTTP/1.1 200"), head
    assert json.loads(body)["scenes"]
