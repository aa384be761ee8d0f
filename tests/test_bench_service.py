"""``python -m bench.service`` runs to its summary on a tiny load (real servers on loopback).

Slow (a few minutes: five ``mtpgo serve`` processes start): ``pytest -m slow tests/test_bench_service.py``.
It checks that the benchmark still runs against the service as it is (a readiness rule it did not
follow once left it waiting 900 s per server), not its figures.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]


def test_bench_service_completes_with_every_cell_and_target_line() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "bench.service", "--requests", "8", "--seconds", "3", "--single", "3"],
        cwd=ROOT,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        capture_output=True,
        text=True,
        timeout=1500,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    rows = [line for line in proc.stdout.splitlines() if line.startswith(("| onnx |", "| torch |"))]
    assert len(rows) == 12  # 2 backends x batching on/off x 3 concurrencies
    assert all(line.split(" | ")[4] == "0" for line in rows), rows  # no request failed
    for backend in ("onnx", "torch"):
        assert f"{backend}, concurrency 64: batching gives" in proc.stdout
    assert "single 9-agent scene, p50 end to end" in proc.stdout
