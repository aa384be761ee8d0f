"""Real (tiny) checkpoints for the service, viewer and client tests, and real uvicorn servers on loopback.

:func:`write_store` builds seeded, randomly initialised small models with the one construction path
(:func:`mtpgo.models.build.build_model`) and writes them with :func:`~mtpgo.models.build.save_checkpoint`,
so the store is exactly what training would ship, only untrained. :func:`running_server` serves an app
with uvicorn in a thread of this process; :func:`running_cli_server` starts the README's entry point
(``python -m mtpgo.cli serve``) as a subprocess. Both pick a free 127.0.0.1 port and wait until
``/health/ready`` answers 200.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
import uvicorn
from fastapi import FastAPI

from mtpgo.collate import collate_batch
from mtpgo.models.build import build_model, save_checkpoint
from mtpgo.models.config import ModelConfig

__all__ = [
    "STORE_MODELS",
    "TINY",
    "free_port",
    "parse_model_id",
    "running_cli_server",
    "running_server",
    "write_store",
]

TINY: dict[str, Any] = {"hidden": 16, "components": 3}  # small enough to export and run in seconds
# one highway and one roundabout model, both with fixed-step solvers (exportable to ONNX)
STORE_MODELS: tuple[str, ...] = ("highd/2xi-rk4", "round/ct-heun")


def parse_model_id(model_id: str) -> tuple[str, str, str]:
    """``"round/2xi-heun"`` -> ``("round", "2xi", "heun")``."""
    dataset, _, rest = model_id.partition("/")
    motion, _, solver = rest.rpartition("-")
    if not (dataset and motion and solver):
        raise ValueError(f"model id {model_id!r} is not <dataset>/<motion>-<solver>")
    return dataset, motion, solver


def write_store(
    root: Path, models: Sequence[str] = STORE_MODELS, seed: int = 0, **config: Any
) -> dict[str, Path]:
    """Write one checkpoint per model id into ``root``; returns ``{model id: path}``.

    Args:
        root: the store directory (created).
        models: model ids ``<dataset>/<motion>-<solver>``.
        seed: torch seed of the weights (the same seed gives the same weights).
        config: :class:`ModelConfig` fields overriding :data:`TINY` (e.g. ``jacobian="autodiff"``).
    """
    paths: dict[str, Path] = {}
    for i, model_id in enumerate(models):
        dataset, motion, solver = parse_model_id(model_id)
        torch.manual_seed(seed + i)
        cfg = ModelConfig(dataset=dataset, motion=motion, solver=solver, **{**TINY, **config})
        path = root / f"{dataset}-{motion}-{solver}.pt"
        meta = {"training": {"data": "none: random weights for tests", "seed": seed + i}, "metrics": {}}
        save_checkpoint(path, build_model(cfg), meta)
        paths[cfg.model_id] = path
    return paths


def free_port() -> int:
    """A free TCP port on 127.0.0.1 (bound, then released)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
    return port


def _ready(url: str) -> dict[str, Any] | None:
    try:
        with urllib.request.urlopen(f"{url}/health/ready", timeout=5) as answer:
            body: dict[str, Any] = json.load(answer)
            return body
    except (urllib.error.URLError, ConnectionError, TimeoutError):
        return None


def _wait_ready(url: str, timeout_s: float, alive: Callable[[], bool], why: Callable[[], str]) -> None:
    deadline = time.monotonic() + timeout_s
    while (_ready(url) or {}).get("ready") is not True:
        if not alive() or time.monotonic() > deadline:
            raise RuntimeError(f"server on {url} not ready after {timeout_s} s: {why()}")
        time.sleep(0.1)


@contextmanager
def running_server(app: FastAPI, timeout_s: float = 300.0) -> Iterator[str]:
    """Serve ``app`` with uvicorn in a thread on a free loopback port; yields its URL once ready."""
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, name=f"uvicorn-{port}", daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    try:
        _wait_ready(
            url, timeout_s, thread.is_alive, lambda: "uvicorn thread exited" if not thread.is_alive() else ""
        )
        yield url
    finally:
        server.should_exit = True
        thread.join(timeout=30)


@contextmanager
def running_cli_server(
    store: Path, env: Mapping[str, str] | None = None, timeout_s: float = 300.0, log: Path | None = None
) -> Iterator[str]:
    """Run ``mtpgo serve`` on ``store`` in a subprocess; yields its base URL once ``/health/ready`` is 200.

    Args:
        store: model store directory.
        env: extra environment (``MTPGO_*`` settings); ONNX graphs go to ``<store>/.onnx-cache``.
        timeout_s: how long to wait for readiness before failing.
        log: file for the server's output (default: ``<store>.log``).

    Raises:
        RuntimeError: the server exited or was not ready in time (the message holds its log's tail).
    """
    port = free_port()
    log = log or store.with_suffix(".log")
    argv = [sys.executable, "-m", "mtpgo.cli", "serve", "--host", "127.0.0.1", "--port", str(port)]
    full_env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE", "OMP_NUM_THREADS": "1", **(env or {})}
    with log.open("wb") as out:
        proc = subprocess.Popen([*argv, "--model-store", str(store)], env=full_env, stdout=out, stderr=out)
    url = f"http://127.0.0.1:{port}"
    try:
        _wait_ready(
            url,
            timeout_s,
            lambda: proc.poll() is None,
            lambda: f"exit {proc.poll()}, log:\n{log.read_text(errors='replace')[-3000:]}",
        )
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def wait_loaded(client: Any, models: int = 1, timeout_s: float = 30.0) -> None:
    """Until a ``TestClient``'s store has loaded ``models`` models (it loads them in the background).

    Polls ``/health/ready``, which is not ready while a road type has no model.
    """
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if client.get("/health/ready").json()["models"] == models:
            return
        time.sleep(0.05)
    raise AssertionError(f"models not loaded: {client.get('/health/ready').text}")


def assert_served_means_are_the_models(served: Mapping[str, Any], model: Any, prepared: Any) -> None:
    """The top component's means of one served scene are ``model``'s on ``prepared``, in the world frame.

    ``prepared`` is the request's scene through :func:`mtpgo.service.prepare.prepare_scene`.
    """
    with torch.no_grad():
        direct = model.predict(collate_batch([prepared.data]))
    best = direct.pi.argmax(-1)
    want = prepared.frame.to_world(direct.mean[torch.arange(len(best)), best].double().numpy())
    got = np.array([agent["components"][0]["means"] for agent in served["agents"]])
    np.testing.assert_allclose(got, want, atol=1e-3, rtol=0)
