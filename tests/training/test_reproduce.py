"""``mtpgo reproduce`` end to end: standard data, a baseline and a training subprocess, store, report."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mtpgo.training.reproduce import ReproduceOptions, _stored_since, reproduce


def test_stored_since_sees_only_entries_written_after_the_start(tmp_path: Path) -> None:
    # the check that keeps --retrain from training again what another reproduce process just stored
    sidecar = tmp_path / "round" / "2xi-rk4.json"
    sidecar.parent.mkdir()
    sidecar.write_text("{}")
    written = sidecar.stat().st_mtime
    assert _stored_since(tmp_path, "round/2xi-rk4", since=written - 1.0)
    assert not _stored_since(tmp_path, "round/2xi-rk4", since=written + 1.0)
    assert not _stored_since(tmp_path, "round/st-rk4", since=0.0)


# reproduce with a training that only sleeps (and no standard data to build), logging to stderr
_SLEEPING_REPRODUCE = """
import logging, sys
from pathlib import Path
import mtpgo.training.reproduce as r
logging.basicConfig(level=logging.INFO)
r.ensure_standard = lambda root: {}
r._train_command = lambda entry, opts, cache, run: [sys.executable, "-c", "import time; time.sleep(300)"]
root = Path(sys.argv[1])
opts = r.ReproduceOptions(
    entries=("round/2xi-rk4",), store=root / "store", data_root=root / "std", runs=root / "runs",
    docs=root / "docs",
)
sys.exit(r.reproduce(opts))
"""


def test_a_terminated_reproduce_stops_its_trainings(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-c", _SLEEPING_REPRODUCE, str(tmp_path)], stderr=subprocess.PIPE, text=True
    )
    assert proc.stderr is not None
    try:
        deadline, child = time.monotonic() + 120, None
        while child is None and time.monotonic() < deadline:
            line = proc.stderr.readline()
            assert line, "reproduce ended before it started the training"
            found = re.search(r"training round/2xi-rk4 \(pid (\d+)", line)
            child = int(found.group(1)) if found else None
        assert child is not None
        os.kill(child, 0)  # it runs
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 128 + signal.SIGTERM
        rest = proc.stderr.read()
    finally:
        proc.kill()
    assert "ending the training of round/2xi-rk4" in rest
    with pytest.raises(ProcessLookupError):  # stopped and reaped, not left training
        os.kill(child, 0)


@pytest.mark.slow
def test_reproduce_trains_evaluates_stores_and_reports(tmp_path: Path) -> None:
    store, runs, docs = tmp_path / "store", tmp_path / "runs", tmp_path / "docs"
    opts = ReproduceOptions(
        entries=("round/cv-rk4", "round/2xi-rk4", "round/st-rk4"),
        jobs=2,  # both trainings, then both evaluations (child processes), side by side
        store=store,
        data_root=tmp_path / "standard",
        runs=runs,
        docs=docs,
        budget_minutes=5.0,
        epochs=2,
        max_steps=3,
        timing_scenes=3,
        calibration_scenes=64,  # the whole fit, on fewer agents
        input_offset=False,
    )
    assert reproduce(opts) == 0
    learned = json.loads((store / "round" / "2xi-rk4.json").read_text())
    assert learned["training"]["steps"] == 3 and learned["training"]["recipe"]["epochs"] == 2
    assert learned["training"]["train_config"]["model"]["input_offset"] is False
    assert learned["metrics"]["ade"] > 0 and learned["inference"]["scenes"] == 3
    assert learned["calibration"]["fitted_on"]["scenes"] == 64
    assert (store / "round" / "cv-rk4.json").is_file() and (store / "round" / "2xi-rk4.pt").is_file()
    assert json.loads((store / "round" / "st-rk4.json").read_text())["training"]["steps"] == 3
    report = (docs / "results.md").read_text()
    assert "round/2xi-rk4" in report and "round/st-rk4" in report and "where the error lies" in report
    assert (tmp_path / "standard" / "standard.json").is_file()

    # a second run finds both in the store: it trains nothing and rewrites the report
    stamp = (runs / "round" / "2xi-rk4" / "train.log").stat().st_mtime_ns
    (docs / "results.md").unlink()
    assert reproduce(opts) == 0
    assert (docs / "results.md").is_file()
    assert (runs / "round" / "2xi-rk4" / "train.log").stat().st_mtime_ns == stamp
