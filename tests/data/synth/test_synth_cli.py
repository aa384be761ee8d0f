"""``mtpgo data synth`` end to end: real SUMO runs through the CLI; seeded, byte-for-byte reproducible."""

from __future__ import annotations

import json
from importlib import metadata
from pathlib import Path

import pytest
from _synth_cli import run_synth, tree_bytes

from mtpgo.data.synth.scenarios import SCENARIOS

# a 12 s recording after 10 s of warm-up: a second or two of SUMO
SHORT = ["--minutes", "0.2", "--recordings", "1", "--set", "warmup=10"]


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_same_seed_same_bytes(scenario: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    runs = {}
    for name, seed in (("a", "5"), ("b", "5"), ("c", "6")):
        assert run_synth(["--scenario", scenario, "--seed", seed, "--out", str(tmp_path / name), *SHORT]) == 0
        runs[name] = tree_bytes(tmp_path / name)
    assert "wrote 1 " + scenario in capsys.readouterr().out
    first = 1 if scenario == "highway" else 0
    image = f"data/{first:02d}_" + ("highway.png" if scenario == "highway" else "background.png")
    expected = {"synth.json", image} | {
        f"data/{first:02d}_{s}.csv" for s in ("tracks", "tracksMeta", "recordingMeta")
    }
    if scenario == "roundabout":
        expected.add("data/locations.json")
    assert set(runs["a"]) == expected
    assert runs["a"] == runs["b"], "same seed: identical files"
    tracks = f"data/{first:02d}_tracks.csv"
    assert runs["a"][tracks] != runs["c"][tracks], "another seed: other traffic"
    manifest = json.loads(runs["a"]["synth.json"])
    assert manifest["seed"] == 5 and manifest["parameters"]["warmup"] == 10.0
    assert manifest["sumo"] == metadata.version("eclipse-sumo")  # releases simulate differently


def test_bad_parameters_are_reported(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = str(tmp_path)
    assert run_synth(["--scenario", "highway", "--out", out, "--minutes", "1", "--set", "lenght=3"]) == 2
    assert "lenght" in capsys.readouterr().err
    assert run_synth(["--scenario", "highway", "--out", out, "--minutes", "0"]) == 2
    assert "minutes must be > 0" in capsys.readouterr().err
    assert run_synth(["--scenario", "roundabout", "--out", out, "--minutes", "1", "--workers", "0"]) == 2
    assert "workers must be >= 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run_synth(["--scenario", "motorway", "--out", out, "--minutes", "1"])
    assert "invalid choice" in capsys.readouterr().err
