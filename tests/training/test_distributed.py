"""Two-process ``torchrun`` training (DDP, gloo) for a few steps."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from mtpgo.models.build import load_checkpoint


def test_torchrun_two_processes(tiny_cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"]
    cmd += ["-m", "mtpgo.cli", "train", "--dataset", "round", "--motion", "2xi", "--data", str(tiny_cache)]
    cmd += [
        "--out",
        str(out),
        "--epochs",
        "1",
        "--batch-size",
        "2",
        "--epoch-scenes",
        "8",
        "--val-scenes",
        "4",
    ]
    cmd += ["--hidden", "8", "--components", "2", "--threads", "1", "--lr", "1e-3"]
    env = os.environ | {"OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "train.json").read_text())
    assert summary["world_size"] == 2 and summary["finished"]
    assert summary["steps"] == 2  # 8 scenes per epoch, 4 per rank, 2 per step
    model, _ = load_checkpoint(out / "best.pt")
    assert model.config.model_id == "round/2xi-rk4"
