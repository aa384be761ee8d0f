"""End to end: ``mtpgo serve`` in a subprocess on a loopback port, with real tiny checkpoints.

One server (session fixture) serves :data:`conftest.STORE_MODELS`: an ONNX model (roundabout) and a
torch one (highway), and skips the corrupt and incompatible checkpoints. Responses are checked against
direct library calls (``load_checkpoint`` + ``build_scene`` + ``model(batch)``) on the same scenes.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import torch
from _service_fakes import BAD_CHECKPOINTS, STORE_MODELS, checkpoint_name
from hypothesis import HealthCheck, given, settings
from test_fuzz import requests

from mtpgo.collate import collate_batch
from mtpgo.data import AgentHistory, HighwayRoad, RoundaboutRoad, build_scene
from mtpgo.models.build import load_checkpoint
from mtpgo.scene import DT, HISTORY_STEPS
from mtpgo.service.app import create_app
from mtpgo.service.settings import Settings

READY_TIMEOUT_S = 420.0  # cold ONNX export of the round model on a loaded 2-core machine


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Server:
    """A running ``mtpgo serve`` process."""

    def __init__(self, store: Path, log: Path, **env: str) -> None:
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = log
        command = [
            sys.executable,
            "-m",
            "mtpgo.cli",
            "serve",
            "--port",
            str(self.port),
            "--model-store",
            str(store),
        ]
        environ = {k: v for k, v in os.environ.items() if not k.startswith("MTPGO_")} | env
        self.process = subprocess.Popen(command, stdout=log.open("wb"), stderr=subprocess.STDOUT, env=environ)

    def wait(self, ready: bool, timeout: float) -> None:
        """Until /health/ready answers (200 if ``ready``, else any answer)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.process.poll() is not None:
                pytest.fail(f"server exited with {self.process.returncode}:\n{self.log.read_text()[-3000:]}")
            try:
                r = httpx.get(f"{self.url}/health/ready", timeout=2.0)
                if r.status_code == 200 or (not ready and "loading" not in r.text):
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.3)
        pytest.fail(f"server not ready after {timeout} s:\n{self.log.read_text()[-3000:]}")

    def stop(self) -> None:
        self.process.terminate()
        try:
            self.process.wait(20)
        except subprocess.TimeoutExpired:
            self.process.kill()


@pytest.fixture(scope="session")
def server(model_store: Path, onnx_cache: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    log = tmp_path_factory.mktemp("logs") / "server.log"
    running = Server(model_store, log, MTPGO_MAX_BATCH_DELAY_MS="20", MTPGO_CACHE_DIR=str(onnx_cache))
    try:
        running.wait(ready=True, timeout=READY_TIMEOUT_S)
        yield running
    finally:
        running.stop()


def _kinematics(p0: tuple[float, float], v: tuple[float, float], n: int) -> np.ndarray:
    """(n, 7) world-frame states at 0.2 s of a constant-velocity agent, the last at t = 0."""
    tau = DT * np.arange(-n + 1, 1)[:, None]
    pos = np.array(p0) + tau * np.array(v)
    out = np.zeros((n, 7))
    out[:, 0:2], out[:, 2:4], out[:, 6] = pos, v, math.atan2(v[1], v[0])
    return out


AGENTS = [
    ((12.0, 5.0), (7.0, 1.0), 4.5, 1.9),
    ((30.0, -4.0), (-5.0, 3.0), 9.0, 2.5),
    ((0.0, 15.0), (0.5, -0.2), 4.0, 1.8),
]


def _body(road: dict[str, Any], dataset: str, y_sign: float) -> dict[str, Any]:
    agents = []
    for i, (p0, v, length, width) in enumerate(AGENTS):
        states = _kinematics(p0, v, HISTORY_STEPS[dataset])
        history = [
            {
                "t": 10.0 + DT * (k - len(states) + 1),
                "x": s[0],
                "y": y_sign * s[1],
                "vx": s[2],
                "vy": y_sign * s[3],
                "ax": 0.0,
                "ay": 0.0,
                "heading": y_sign * s[6],
            }
            for k, s in enumerate(states)
        ]
        agents.append({"id": i, "class": "car", "length": length, "width": width, "history": history})
    return {"scenes": [{"road": road, "agents": agents, "y_axis": "up" if y_sign > 0 else "down"}]}


def _direct(store: Path, model_id: str, road: HighwayRoad | RoundaboutRoad) -> np.ndarray:
    """Means (n, M, H, 2) in the world frame from the library alone, components by decreasing weight."""
    model, _ = load_checkpoint(store / checkpoint_name(model_id))
    dataset = model.config.dataset
    steps = HISTORY_STEPS[dataset]
    histories = [
        AgentHistory(_kinematics(p0, v, steps), np.ones(steps, bool), length, width, "car", i)
        for i, (p0, v, length, width) in enumerate(AGENTS)
    ]
    data, frame = build_scene(histories, road, dataset)
    with torch.no_grad():
        pred = model(collate_batch([data]))
    order = torch.argsort(pred.pi, dim=1, descending=True, stable=True)
    mean = torch.take_along_dim(pred.mean, order[:, :, None, None], dim=1)
    return frame.to_world(mean.double().numpy())


@pytest.mark.parametrize("y_sign", [1.0, -1.0])
@pytest.mark.parametrize("config", STORE_MODELS, ids=lambda c: c.model_id)
def test_means_match_direct_library_call(
    server: Server, model_store: Path, config: Any, y_sign: float
) -> None:
    if config.dataset == "highd":
        markings = [-6.0, -2.5, 1.0, 4.5, 8.0]
        road_json: dict[str, Any] = {
            "type": "highway",
            "lane_markings": [y_sign * m for m in markings],
            "driving_direction": 2,
        }
        road: HighwayRoad | RoundaboutRoad = HighwayRoad(markings, 2)
    else:
        road_json, road = (
            {"type": "roundabout", "centre": [20.0, y_sign * 10.0]},
            RoundaboutRoad((20.0, 10.0)),
        )
    r = httpx.post(f"{server.url}/predict", json=_body(road_json, config.dataset, y_sign), timeout=60)
    assert r.status_code == 200, r.text
    (scene,) = r.json()["scenes"]
    assert scene["model"] == config.model_id
    assert scene["backend"] == ("onnx" if config.solver == "ef" else "torch")
    got = np.array([[c["means"] for c in a["components"]] for a in scene["agents"]])
    got[..., 1] *= y_sign
    np.testing.assert_allclose(got, _direct(model_store, config.model_id, road), atol=2e-3, rtol=0)
    assert "inference;dur=" in r.headers["server-timing"]


def test_models_health_and_skipped_checkpoints(server: Server) -> None:
    listing = httpx.get(f"{server.url}/models").json()
    assert {m["id"]: m["backend"] for m in listing["models"]} == {
        "round/2xi-ef": "onnx",
        "highd/1xi-dopri5": "torch",
    }
    assert sorted(s["checkpoint"] for s in listing["skipped"]) == sorted(BAD_CHECKPOINTS)
    assert all(s["reason"] for s in listing["skipped"])
    one = httpx.get(f"{server.url}/models/highd/1xi-dopri5").json()
    assert one["metrics"] == {"ade": 2.0, "fde": 3.0} and one["parameters"] > 0 and one["default"]
    ready = httpx.get(f"{server.url}/health/ready").json()
    assert ready["ready"] and ready["models"] == 2 and ready["skipped"] == 2
    assert httpx.get(f"{server.url}/health/live").status_code == 200


def test_concurrent_requests_share_batches(server: Server) -> None:
    body = _body({"type": "roundabout", "centre": [20.0, 10.0]}, "round", 1.0)

    async def burst() -> list[httpx.Response]:
        async with httpx.AsyncClient(base_url=server.url, timeout=60) as client:
            return list(await asyncio.gather(*(client.post("/predict", json=body) for _ in range(12))))

    responses = asyncio.run(burst())
    assert all(r.status_code == 200 for r in responses)
    sizes = [r.json()["timing"]["batch_scenes"] for r in responses]
    assert max(sizes) > 1, sizes  # requests arriving while a batch runs are merged into the next one
    text = httpx.get(f"{server.url}/metrics").text
    assert 'mtpgo_batch_scenes_count{model="round/2xi-ef"}' in text
    assert 'route="/predict",status="200"' in text


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(body=requests())
def test_fuzz_real_models_no_5xx(server: Server, body: Any) -> None:
    if isinstance(body, dict) and isinstance(body.get("model"), str):
        body = body | {
            "model": {"round/2xi-rk4": "round/2xi-ef", "highd/2xi-rk4": "highd/1xi-dopri5"}.get(
                body["model"], body["model"]
            )
        }
    content = json.dumps(body, allow_nan=True).encode()
    r = httpx.post(
        f"{server.url}/predict", content=content, headers={"content-type": "application/json"}, timeout=60
    )
    assert r.status_code < 500, (r.status_code, r.text[:500])


def test_empty_store_serves_but_is_not_ready(tmp_path: Path) -> None:
    """The real lifespan on an empty store (in process: the CLI path is the session server's)."""
    app = create_app(Settings(model_store=tmp_path / "empty-store"))

    async def scenario() -> None:
        async with app.router.lifespan_context(app):
            await app.state.loading
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://service") as client:
                ready = await client.get("/health/ready")
                assert ready.status_code == 503 and "no model loaded" in ready.json()["reason"]
                body = _body({"type": "roundabout", "centre": [0.0, 0.0]}, "round", 1.0)
                r = await client.post("/predict", json=body)
                assert r.status_code == 503 and "roundabout" in r.json()["message"]
                assert (await client.get("/models")).json()["models"] == []

    asyncio.run(scenario())
