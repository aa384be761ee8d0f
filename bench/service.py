"""Load benchmark of the prediction service on loopback: ``python -m bench.service``.

Starts real ``mtpgo serve`` processes, one at a time, on free 127.0.0.1 ports over a store of
randomly initialised paper-sized models (timing does not depend on training), and drives them with the
a light asyncio load generator in this process (raw HTTP/1.1 on kept-alive loopback connections; the
SDK's ``Client`` waits for readiness):

1. Load: throughput and client-side p50/p99 latency of 9-agent roundabout scenes at concurrency 1, 16
   and 64, with batching on (the defaults: up to 192 agents, no added delay) and off (one graph per request:
   ``MTPGO_MAX_BATCH_AGENTS=1``, no delay), on the ONNX and the torch backend.
2. Single scene: one 9-agent scene at a time on the ONNX backend vs the same model on eager torch with
   autodiff EKF Jacobians (``jacobian="autodiff"``).

Each server's peak resident set size (``VmHWM``) is printed when it stops and in the summary.
Every cell is bounded in count and time (``--requests``, ``--seconds``); targets are printed as ratios
against the baseline measured in the same run. The client and the server share the machine's cores.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from mtpgo_client import (
    APIConnectionError,
    Client,
    PredictRequest,
    RoundaboutRoad,
    SceneInput,
    scene_from_arrays,
)

from mtpgo.models.build import build_model, save_checkpoint
from mtpgo.models.config import ModelConfig

MODEL = ModelConfig(dataset="round", motion="2xi", solver="rk4")  # as the shipped store
CONCURRENCY = (1, 16, 64)
AGENTS = 9
CENTRE = (81.0, -47.0)


def scene(agents: int = AGENTS, seed: int = 0) -> SceneInput:
    """A roundabout scene: ``agents`` vehicles on the ring and its approaches, 3 s at 0.2 s."""
    rng = np.random.default_rng(seed)
    t = 500.0 + 0.2 * np.arange(16)
    radius = rng.uniform(15.0, 35.0, agents)
    angle0 = np.linspace(0.0, 2 * math.pi, agents, endpoint=False) + rng.uniform(-0.2, 0.2, agents)
    omega = rng.uniform(5.0, 10.0, agents) / radius
    angle = angle0[:, None] + omega[:, None] * (t - t[0])[None]
    pos = np.stack(
        [CENTRE[0] + radius[:, None] * np.cos(angle), CENTRE[1] + radius[:, None] * np.sin(angle)], -1
    )
    road = RoundaboutRoad(type="roundabout", centre=CENTRE)
    return scene_from_arrays(t, pos, road=road, lengths=4.5, widths=1.8, scene_id=f"bench-{seed}")


def write_store(root: Path, jacobian: str) -> Path:
    """A store holding MODEL (seeded weights) with the given EKF Jacobian; the same weights every call.

    Its highD counterpart is stored too (the service is ready only with a model for each road type);
    the benchmark's scenes are roundabout scenes, so only MODEL answers them.
    """
    store = root / f"store-{jacobian}"
    for model in (MODEL, dataclasses.replace(MODEL, dataset="highd")):
        torch.manual_seed(0)
        path = store / f"{model.dataset}-{model.motion}-{model.solver}.pt"
        save_checkpoint(path, build_model(dataclasses.replace(model, jacobian=jacobian)), {"bench": True})
    return store


def free_port() -> int:
    """A free TCP port on localhost."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
    return port


PEAK_RSS: list[tuple[str, float]] = []  # (server, peak resident set [MB]) of every server run


def peak_rss_mb(pid: int) -> float:
    """Peak resident set size of a running process [MB] (Linux ``VmHWM``; NaN elsewhere)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return math.nan


def _wait_ready(client: Client, proc: subprocess.Popen[bytes], log: Path, timeout_s: float = 900.0) -> None:
    """Wait until the server is ready; stop at once, with its reason, if it exits or stays not ready.

    A service whose loading has ended but that is not ready (e.g. no model for a road type) stays so.
    """
    deadline = time.monotonic() + timeout_s
    while proc.poll() is None:
        try:
            status = client.ready()
        except APIConnectionError:  # not listening yet
            status = None
        if status is not None and status.ready:
            return
        if status is not None and "loading" not in (status.reason or ""):
            raise RuntimeError(f"mtpgo serve not ready: {status.reason}; log: {log}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"mtpgo serve not ready after {timeout_s} s; log: {log}")
        time.sleep(0.25)
    raise RuntimeError(f"mtpgo serve exited with {proc.returncode} before it was ready; log: {log}")


@contextmanager
def server(store: Path, cache: Path, backend: str, batching: bool, log: Path) -> Iterator[str]:
    """A running ``mtpgo serve`` on loopback; yields its URL once ready."""
    port = free_port()
    env = {
        **os.environ,
        "MTPGO_BACKEND": backend,
        "MTPGO_CACHE_DIR": str(cache),
        "MTPGO_THREADS": "1",
        "MTPGO_QUEUE_SIZE": "1024",
        "OMP_WAIT_POLICY": "PASSIVE",
        "OMP_NUM_THREADS": "1",
    }
    if not batching:
        env |= {"MTPGO_MAX_BATCH_AGENTS": "1", "MTPGO_MAX_BATCH_DELAY_MS": "0"}
    argv = [sys.executable, "-m", "mtpgo.cli", "serve", "--host", "127.0.0.1", "--port", str(port)]
    with log.open("ab") as out:
        proc = subprocess.Popen([*argv, "--model-store", str(store)], env=env, stdout=out, stderr=out)
    url = f"http://127.0.0.1:{port}"
    try:
        with Client(url, max_retries=0) as client:
            _wait_ready(client, proc, log)
        yield url
    finally:
        PEAK_RSS.append(
            (f"{store.name}, {backend}, batching {'on' if batching else 'off'}", peak_rss_mb(proc.pid))
        )
        print(f"  server peak RSS: {PEAK_RSS[-1][1]:.0f} MB ({PEAK_RSS[-1][0]})", flush=True)
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@dataclass
class Cell:
    """What one load cell measured."""

    done: int
    errors: int
    seconds: float
    latencies_ms: list[float]
    batch_scenes: list[int]
    inference_ms: list[float]

    def row(self) -> tuple[float, float, float, float, float]:
        """The table row: requests/s, p50 and p99 latency [ms], mean batch scenes, median inference [ms]."""
        lat = np.asarray(self.latencies_ms)
        return (
            self.done / self.seconds,
            float(np.percentile(lat, 50)),
            float(np.percentile(lat, 99)),
            float(np.mean(self.batch_scenes)),
            float(np.median(self.inference_ms)),
        )


async def _post(
    reader: asyncio.StreamReader, writer: asyncio.StreamWriter, request: bytes
) -> tuple[int, bytes]:
    """One HTTP/1.1 request on a kept-alive connection: status and body (``Content-Length`` framed)."""
    writer.write(request)
    await writer.drain()
    head = await reader.readuntil(b"\r\n\r\n")
    status = int(head[9:12])
    length = 0
    for line in head.split(b"\r\n")[1:]:
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"content-length":
            length = int(value)
    return status, await reader.readexactly(length)


def _timing(body: bytes) -> dict[str, float]:
    """The top-level ``timing`` object, the last member of a prediction (the rest is not decoded)."""
    at = body.rfind(b'"timing":')
    timing: dict[str, float] = json.loads(body[at + len(b'"timing":') : -1])
    return timing


async def load(url: str, body: bytes, concurrency: int, requests: int, seconds: float) -> Cell:
    """``concurrency`` workers post ``body`` back to back until ``requests`` are sent or time is up.

    The load generator shares the cores with the server, so it is kept as light as a Python client can
    be: one kept-alive loopback connection per worker, the request bytes built once, HTTP/1.1 framing
    by hand and only the answer's ``timing`` decoded (an httpx client that decoded every answer took
    10 ms of CPU per 9-agent request, half the server's). The SDK is what the tests exercise.
    """
    cell = Cell(0, 0, 0.0, [], [], [])
    host, port = url.removeprefix("http://").split(":")
    request = (
        f"POST /predict HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/json\r\n"
        f"Content-Length: {len(body)}\r\n\r\n"
    ).encode() + body
    connections = [await asyncio.open_connection(host, int(port)) for _ in range(concurrency)]
    try:
        for _ in range(3):  # warm the connection and the model
            status, answer = await _post(*connections[0], request)
            if status != 200:
                raise RuntimeError(f"warm-up request answered {status}: {answer[:300]!r}")
        sent = 0
        deadline = time.perf_counter() + seconds

        async def worker(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            nonlocal sent
            while sent < requests and time.perf_counter() < deadline:
                sent += 1
                start = time.perf_counter()
                try:
                    status, answer = await _post(reader, writer, request)
                except (OSError, asyncio.IncompleteReadError, ValueError):  # the server dropped it
                    cell.errors += 1
                    writer.close()
                    reader, writer = await asyncio.open_connection(host, int(port))
                    connections.append((reader, writer))
                    continue
                if status != 200:  # counted, not raised: a benchmark reports its failures
                    cell.errors += 1
                    continue
                cell.latencies_ms.append(1e3 * (time.perf_counter() - start))
                timing = _timing(answer)
                cell.batch_scenes.append(int(timing["batch_scenes"]))
                cell.inference_ms.append(timing["inference_ms"])
                cell.done += 1

        start = time.perf_counter()
        await asyncio.gather(*(worker(r, w) for r, w in connections))
        cell.seconds = time.perf_counter() - start
    finally:
        for _, writer in connections:
            writer.close()
    return cell


def main() -> None:
    """Run the load cells against a local service and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=320, help="requests per load cell at most")
    parser.add_argument("--seconds", type=float, default=20.0, help="seconds per load cell at most")
    parser.add_argument("--single", type=int, default=30, help="sequential requests of the single-scene test")
    args = parser.parse_args()
    torch.set_num_threads(1)
    body = PredictRequest(scenes=[scene()]).model_dump_json(by_alias=True, exclude_none=True).encode()
    rows: list[tuple[str, str, int, Cell]] = []
    single: dict[str, Cell] = {}
    with tempfile.TemporaryDirectory(prefix="mtpgo-bench-") as tmp:
        root = Path(tmp)
        closed, autodiff, cache, log = (
            write_store(root, "closed"),
            write_store(root, "autodiff"),
            root / "onnx",
            root / "log",
        )
        print(f"model {MODEL.model_id}: 9-agent roundabout scenes; server logs in {log} (kept until exit)")
        for backend in ("onnx", "torch"):
            for batching in (True, False):
                with server(closed, cache, backend, batching, log) as url:
                    for c in CONCURRENCY:
                        requests = args.requests if c > 1 else max(args.requests // 8, 20)
                        cell = asyncio.run(load(url, body, c, requests, args.seconds))
                        rows.append((backend, "on" if batching else "off", c, cell))
                        print(
                            f"  {backend:5s} batching {rows[-1][1]:3s} c={c:2d}: {cell.row()[0]:7.1f} req/s",
                            flush=True,
                        )
                    if batching and backend == "onnx":
                        single["onnx"] = asyncio.run(load(url, body, 1, args.single, args.seconds))
        with server(autodiff, cache, "torch", True, log) as url:
            single["torch-autodiff"] = asyncio.run(load(url, body, 1, args.single, args.seconds))
    report(rows, single)


HEADER = (
    "backend",
    "batching",
    "concurrency",
    "requests",
    "errors",
    "req/s",
    "p50 ms",
    "p99 ms",
    "scenes/batch",
    "infer ms",
)


def report(rows: list[tuple[str, str, int, Cell]], single: dict[str, Cell]) -> None:
    """Print the load table (markdown) and the targets as ratios against this run's baselines."""
    print("\n| " + " | ".join(HEADER) + " |\n|" + "---|" * len(HEADER))
    table: dict[tuple[str, str, int], tuple[float, ...]] = {}
    for backend, batching, c, cell in rows:
        r = table[(backend, batching, c)] = cell.row()
        cells = [backend, batching, str(c), str(cell.done), str(cell.errors), *(f"{v:.1f}" for v in r)]
        print("| " + " | ".join(cells) + " |")
    print()
    top = max(CONCURRENCY)
    for backend in ("onnx", "torch"):
        on, off = table[(backend, "on", top)], table[(backend, "off", top)]
        ratio = on[0] / off[0]
        verdict = "met" if ratio >= 3.0 and on[2] < off[2] else "MISSED"
        print(
            f"{backend}, concurrency {top}: batching gives {ratio:.1f}x the throughput of no batching "
            f"(target >= 3x), p99 {on[2]:.0f} ms vs {off[2]:.0f} ms (target: lower) -> {verdict}"
        )
    onnx, eager = single["onnx"].row(), single["torch-autodiff"].row()
    ratio = eager[1] / onnx[1]
    print(
        f"single {AGENTS}-agent scene, p50 end to end: onnx {onnx[1]:.1f} ms, eager torch + autodiff "
        f"{eager[1]:.1f} ms -> {ratio:.1f}x (target >= 5x) -> {'met' if ratio >= 5.0 else 'MISSED'}; "
        f"server inference {onnx[4]:.1f} vs {eager[4]:.1f} ms ({eager[4] / onnx[4]:.1f}x)"
    )
    for name, peak in PEAK_RSS:
        print(f"server peak RSS ({name}): {peak:.0f} MB")


if __name__ == "__main__":
    main()
