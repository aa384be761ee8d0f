"""Real (tiny) checkpoints for the service and client tests, and a real ``mtpgo serve`` on loopback.

:func:`write_store` builds seeded, randomly initialised small models with the one construction path
(:func:`mtpgo.models.build.build_model`) and writes them with :func:`~mtpgo.models.build.save_checkpoint`,
so the store is exactly what training would ship, only untrained. :func:`running_server` starts the
README's entry point (``python -m mtpgo.cli serve``) on a free 127.0.0.1 port and waits for readiness.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch

from mtpgo.models.build import build_model, save_checkpoint
from mtpgo.models.config import ModelConfig

__all__ = ["STORE_MODELS", "TINY", "free_port", "running_server", "write_store"]

TINY: dict[str, Any] = {"hidden": 16, "components": 3}  # small enough to export and run in seconds
# (dataset, motion, solver): one highway and one roundabout model, both with fixed-step solvers (exportable)
STORE_MODELS: tuple[tuple[str, str, str], ...] = (("highd", "2xi", "rk4"), ("round", "ct", "heun"))


def write_store(
    root: Path, models: Sequence[tuple[str, str, str]] = STORE_MODELS, seed: int = 0, **config: Any
) -> dict[str, Path]:
    """Write one checkpoint per ``(dataset, motion, solver)`` into ``root``; returns ``{model id: path}``.

    Args:
        root: the store directory (created).
        models: which models.
        seed: torch seed of the weights (the same seed gives the same bytes).
        config: :class:`ModelConfig` fields overriding :data:`TINY` (e.g. ``jacobian="autodiff"``).
    """
    paths: dict[str, Path] = {}
    for i, (dataset, motion, solver) in enumerate(models):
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


@contextmanager
def running_server(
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
        deadline = time.monotonic() + timeout_s
        while (_ready(url) or {}).get("ready") is not True:
            if proc.poll() is not None or time.monotonic() > deadline:
                tail = log.read_text(errors="replace")[-3000:]
                raise RuntimeError(f"mtpgo serve (exit {proc.poll()}) not ready on {url}:\n{tail}")
            time.sleep(0.2)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
