"""``mtpgo data prepare`` and ``mtpgo data report`` end to end on tiny recordings."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
from _data_recordings import straight_highd, write_highd

from mtpgo.data.cache import load_split
from mtpgo.data.cli import add_data_commands


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="mtpgo")
    sub = parser.add_subparsers(dest="command", required=True)
    data_sub = sub.add_parser("data").add_subparsers(dest="data_command", required=True)
    add_data_commands(data_sub)
    args = parser.parse_args(argv)
    return int(args.func(args))


def _raw(folder: Path) -> Path:
    for rec_id in (1, 2, 3):
        cars = [straight_highd(k, 1, 200, 20.0 * k, 27.0 + 3.5 * (k % 3), 25.0) for k in range(1, 5)]
        cars += [straight_highd(10 + k, 1, 200, 420.0 - 20.0 * k, 13.0, -28.0) for k in range(1, 3)]
        write_highd(folder / "data", rec_id, cars)
    return folder


def test_prepare_and_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    raw, out = _raw(tmp_path / "highD"), tmp_path / "cache"
    argv = ["data", "prepare", "--dataset", "highd", "--raw", str(raw), "--out", str(out), "--stride", "2"]
    assert _run([*argv, "--workers", "1"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["cached"] is False and sum(summary["samples"].values()) > 0
    assert _run([*argv, "--workers", "1"]) == 0
    assert json.loads(capsys.readouterr().out)["cached"] is True
    assert len(load_split(out, "highd", "train")) == summary["samples"]["train"]

    assert _run(["data", "report", "--dataset", "highd", "--raw", str(raw), "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3
    stats = json.loads(lines[0])
    assert stats["recording_id"] == 1 and stats["overlaps"] == 0 and stats["lat_speed_max"] == 0.0
    assert _run(["data", "report", "--dataset", "highd", "--raw", str(raw)]) == 0
    assert "highd recording 2: 6 tracks" in capsys.readouterr().out


def test_bad_centre_option_is_a_usage_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        _run(
            [
                "data",
                "prepare",
                "--dataset",
                "round",
                "--raw",
                str(tmp_path),
                "--out",
                str(tmp_path),
                "--centre",
                "1",
            ]
        )
    assert "--centre must be X,Y in metres, got '1'" in capsys.readouterr().err


def test_mtpgo_console_script_has_data_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("mtpgo.data.synth.cli", reason="the SUMO generator registers `mtpgo data synth`")
    from mtpgo.cli import main

    raw = _raw(tmp_path / "highD")
    assert main(["data", "report", "--dataset", "highd", "--raw", str(raw), "--frame-step", "5"]) == 0
    assert "highd recording 1" in capsys.readouterr().out
