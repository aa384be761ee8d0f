"""Overload (issue 17, done-when): concurrency 256, the largest allowed request and 200 slow clients at
once against one ``mtpgo serve`` leave it ready, its memory back near idle and its answers unchanged.

Slow (about a minute): ``pytest -m slow tests/service/test_overload.py``.
"""

from __future__ import annotations

import asyncio
import copy
import json
import os
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from _store import free_port, write_store

from mtpgo.service.wire_examples import EXAMPLE_REQUEST

pytestmark = pytest.mark.slow
CONCURRENCY = 256
REQUESTS_PER_WORKER = 3
SLOW_CLIENTS = 200


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


def _get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=30) as answer:
            return answer.status, answer.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


def _post(url: str, body: dict[str, Any]) -> tuple[int, dict[str, Any]]:
    request = urllib.request.Request(
        url, json.dumps(body).encode(), {"content-type": "application/json"}, method="POST"
    )
    try:
        with urllib.request.urlopen(request, timeout=120) as answer:
            return answer.status, json.load(answer)
    except urllib.error.HTTPError as exc:
        return exc.code, json.load(exc)


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, int]]:
    store = tmp_path_factory.mktemp("overload-store")
    write_store(store)
    port = free_port()
    env = {
        **os.environ,
        "MTPGO_BACKEND": "torch",
        "MTPGO_HEADER_TIMEOUT_S": "3",
        "OMP_NUM_THREADS": "1",
        "OMP_WAIT_POLICY": "PASSIVE",
    }
    argv = [sys.executable, "-m", "mtpgo.cli", "serve", "--port", str(port), "--model-store", str(store)]
    log = store.with_suffix(".log")
    with log.open("wb") as out:
        proc = subprocess.Popen([*argv, "--log-level", "warning"], env=env, stdout=out, stderr=out)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 300
        while True:
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()[-3000:]
            try:
                if _get(f"{url}/health/ready")[0] == 200:
                    break
            except OSError:
                pass
            time.sleep(0.3)
        yield url, proc.pid
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def _largest_request() -> dict[str, Any]:
    """max_request_agents (512) agents: 8 scenes of max_agents (64) agents each."""
    base = EXAMPLE_REQUEST["scenes"][0]
    agents = []
    for k in range(64):
        agent = copy.deepcopy(base["agents"][k % 2])
        agent["id"] = k
        for state in agent["history"]:
            state["x"] += 6.0 * (k // 2)
        agents.append(agent)
    scene = {**copy.deepcopy(base), "agents": agents}
    return {"scenes": [{**scene, "id": f"big-{i}"} for i in range(8)]}


async def _worker(port: int, body: bytes, codes: list[int]) -> None:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    head = (
        f"POST /predict HTTP/1.1\r\nhost: x\r\ncontent-type: application/json\r\n"
        f"content-length: {len(body)}\r\n\r\n"
    ).encode()
    try:
        for _ in range(REQUESTS_PER_WORKER):
            writer.write(head + body)
            status_line = await reader.readline()
            length = 0
            while (line := await reader.readline()) not in (b"\r\n", b""):
                if line.lower().startswith(b"content-length:"):
                    length = int(line.split(b":")[1])
            await reader.readexactly(length)
            codes.append(int(status_line.split()[1]))
            if b"connection: close" in status_line.lower():
                break
    except (ConnectionError, asyncio.IncompleteReadError):
        codes.append(-1)
    finally:
        writer.close()


async def _slow_client(port: int, hold_s: float) -> bytes:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.write(b"POST /predict HTTP/1.1\r\nhost: x\r\ncontent-length: 100\r\n")  # never finished
    try:
        return await asyncio.wait_for(reader.read(200), hold_s)
    except TimeoutError:
        return b""
    finally:
        writer.close()


async def _storm(port: int, body: bytes) -> tuple[list[int], list[bytes]]:
    codes: list[int] = []
    slow = [asyncio.ensure_future(_slow_client(port, 30.0)) for _ in range(SLOW_CLIENTS)]
    workers = [asyncio.ensure_future(_worker(port, body, codes)) for _ in range(CONCURRENCY)]
    await asyncio.gather(*workers)
    return codes, list(await asyncio.gather(*slow))


def test_overload_leaves_the_server_healthy(server: tuple[str, int]) -> None:
    url, pid = server
    port = int(url.rsplit(":", 1)[1])
    reference = copy.deepcopy(EXAMPLE_REQUEST)
    status, before = _post(f"{url}/predict", reference)
    assert status == 200
    time.sleep(1.0)
    idle = _rss_mb(pid)

    big: dict[str, Any] = {}

    def largest() -> None:
        big["status"], big["body"] = _post(f"{url}/predict", _largest_request())

    import threading

    thread = threading.Thread(target=largest)
    thread.start()
    codes, slow_answers = asyncio.run(_storm(port, json.dumps(reference).encode()))
    thread.join(300)

    print(
        f"overload: idle RSS {idle:.0f} MB; largest request {big['status']}; "
        f"{len(codes)} answers {dict(sorted((c, codes.count(c)) for c in set(codes)))}"
    )
    assert big["status"] in (200, 504), big  # answered, in time or at its deadline
    assert -1 not in codes and set(codes) <= {200, 503, 504}, sorted(set(codes))
    assert codes.count(200) > 0
    assert all(a.startswith(b"HTTP/1.1 408") for a in slow_answers), {a[:40] for a in slow_answers}

    assert _get(f"{url}/health/ready")[0] == 200
    time.sleep(2.0)
    after = _rss_mb(pid)
    print(f"overload: RSS after {after:.0f} MB ({after / idle:.2f} x idle)")
    assert after <= 1.2 * idle, (idle, after)
    status, again = _post(f"{url}/predict", reference)
    assert status == 200
    strip = lambda body: [s["agents"] for s in body["scenes"]]  # noqa: E731 (timing differs)
    assert strip(again) == strip(before)
