"""Schemathesis fuzz of the prediction service on loopback: ``python -m bench.fuzz_service`` (``make fuzz``).

Starts ``mtpgo serve`` (with its HTTP limits) on a store of two small seeded models (a highway and a
roundabout one; random weights: the fuzz is about the wire, not the predictions), then runs
``schemathesis run --checks all`` against its OpenAPI document, every operation, ``--max-examples``
cases each (the default, 700, gave 6793 cases over the service's 8 operations and all phases), with the
configuration in ``bench/schemathesis.toml`` (which 4xx answers a schema-valid body may get, and why).
Exits non-zero when schemathesis reports any failure (a 5xx is one).
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import torch

from mtpgo.models.build import build_model
from mtpgo.models.config import ModelConfig
from mtpgo.training.store import write_entry

MODELS = (
    ModelConfig(dataset="highd", motion="2xi", solver="rk4", hidden=16, components=3),
    ModelConfig(dataset="round", motion="st", solver="dopri5", hidden=16, components=3),
)


def write_store(root: Path) -> Path:
    """The fuzz store: :data:`MODELS` with seeded weights and sidecars, as training writes them."""
    for i, config in enumerate(MODELS):
        torch.manual_seed(i)
        write_entry(root, build_model(config), {"metrics": {"ade": 1.0 + i}, "training": {"data": "none"}})
    return root


def free_port() -> int:
    """A free TCP port on localhost."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
    return port


def wait_ready(url: str, proc: subprocess.Popen[bytes], timeout_s: float = 600.0) -> None:
    """Wait until the server at ``url`` is ready; raise if it exits or ``timeout_s`` passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}")
        try:
            with urllib.request.urlopen(f"{url}/health/ready", timeout=5) as answer:
                if answer.status == 200:
                    return
        except OSError:
            pass
        time.sleep(0.5)
    raise RuntimeError(f"server on {url} not ready after {timeout_s} s")


def main() -> int:
    """Serve a seeded store and run schemathesis against it; its exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-examples", type=int, default=700, help="cases per API operation")
    parser.add_argument("--workers", type=int, default=1, help="schemathesis workers")
    args = parser.parse_args()
    st = shutil.which("schemathesis") or str(Path(sys.executable).with_name("schemathesis"))
    with tempfile.TemporaryDirectory(prefix="mtpgo-fuzz-") as tmp:
        store = write_store(Path(tmp) / "store")
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        env = {**os.environ, "MTPGO_BACKEND": "torch", "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"}
        argv = [sys.executable, "-m", "mtpgo.cli", "serve", "--port", str(port), "--model-store", str(store)]
        log = Path(tmp) / "server.log"
        with log.open("wb") as out:
            proc = subprocess.Popen([*argv, "--log-level", "warning"], env=env, stdout=out, stderr=out)
        try:
            wait_ready(url, proc)
            command = [
                st,
                "--config-file",
                str(Path(__file__).with_name("schemathesis.toml")),
                "run",
                f"{url}/openapi.json",
                "--checks",
                "all",
                "--max-examples",
                str(args.max_examples),
                "--workers",
                str(args.workers),
                "--continue-on-failure",
                "--suppress-health-check",
                "all",
            ]
            print(" ".join(command[1:]), flush=True)
            code = subprocess.call(command, cwd=tmp)  # its .schemathesis/ state stays in tmp
        finally:
            proc.terminate()
            proc.wait(timeout=30)
            errors = [line for line in log.read_text(errors="replace").splitlines() if "Traceback" in line]
            print(f"server log: {len(errors)} tracebacks")
    return code


if __name__ == "__main__":
    sys.exit(main())
