"""The store layout, metadata == ``mtpgo evaluate`` of the stored checkpoint, and the baselines' Q fit."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
from torch.utils.data import Subset

from mtpgo.cli import main
from mtpgo.collate import collate_batch
from mtpgo.data.cache import load_split, prepare
from mtpgo.data.dataset import spread
from mtpgo.data.preprocess import PreprocessConfig
from mtpgo.models.build import load_checkpoint
from mtpgo.models.config import ModelConfig
from mtpgo.models.metrics import METRICS, MetricAccumulator
from mtpgo.training.config import TrainConfig
from mtpgo.training.evaluate import _as_double, baseline_model, fit_baseline_noise, full_evaluation
from mtpgo.training.paper import BASELINES
from mtpgo.training.standard import DEFAULT_ROOT, cache_dir, ensure_standard
from mtpgo.training.store import (
    DEFAULT_STORE,
    entry_paths,
    read_entries,
    read_entry,
    store_size,
    trained_on_corpus,
    write_entry,
)
from mtpgo.training.trainer import train


def _cli_metrics(checkpoint: Path, data: Path, out: Path, capsys: pytest.CaptureFixture[str]) -> dict:
    code = main(
        ["evaluate", str(checkpoint), "--data", str(data), "--json", str(out), "--timing-scenes", "2"]
    )
    assert code == 0
    assert "ADE" in capsys.readouterr().out  # the table
    return json.loads(out.read_text())


def test_metadata_matches_mtpgo_evaluate(
    tiny_config: TrainConfig, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    best = train(tiny_config).best
    assert best is not None
    model, _ = load_checkpoint(best)
    store = tmp_path / "store"
    result = full_evaluation(model, Path(tiny_config.data), timing_scenes=3)
    pt, side = write_entry(store, model, {**result, "training": {"seconds": 1.0}})
    assert (pt, side) == entry_paths(store, "round/2xi-rk4")
    meta = read_entry(store, "round/2xi-rk4")
    assert meta is not None and list(read_entries(store)) == ["round/2xi-rk4"]
    assert meta["checkpoint"] == "round/2xi-rk4.pt" and set(meta["input_bounds"]) == {"ax", "ay"}
    assert ModelConfig.from_dict(meta["model_config"]) == model.config
    assert (
        meta["inference"]["scenes"] == 3 and meta["inference"]["ci95_ms"][0] <= meta["inference"]["mean_ms"]
    )
    _, ckpt_meta = load_checkpoint(pt)
    assert ckpt_meta["metrics"] == meta["metrics"]  # sidecar and checkpoint agree
    again = _cli_metrics(pt, Path(tiny_config.data), tmp_path / "eval.json", capsys)
    for key in METRICS:
        assert again["metrics"][key] == pytest.approx(meta["metrics"][key], rel=1e-6, abs=1e-9)


def test_entry_ids_are_checked() -> None:
    for bad in ("round", "round/2xi", "../x/2xi-rk4", "a/b/c-d"):
        with pytest.raises(ValueError, match="model id must be"):
            entry_paths(Path("store"), bad)


@pytest.mark.parametrize("motion", BASELINES)
def test_baseline_noise_fit_minimises_the_training_anll(tiny_cache: Path, motion: str) -> None:
    train_ds = load_split(tiny_cache, "round", "train")
    config = ModelConfig(dataset="round", motion=motion)
    sigma, record = fit_baseline_noise(config, train_ds, scenes=32)
    picked = Subset(train_ds, spread(len(train_ds), 32))  # the scenes the fit uses
    batch = collate_batch([picked[i] for i in range(32)])
    double = _as_double(batch)

    def anll(s: tuple[float, float]) -> float:
        # in float64 as the fit: CTRV's first-step covariances are too ill-conditioned for float32
        acc = MetricAccumulator()
        with torch.no_grad():
            acc.update_prediction(baseline_model(config, s).double().eval()(double), double)
        return acc.compute()["anll"]

    assert record["anll"] == pytest.approx(anll(sigma), rel=1e-5)  # the exact-in-Q shortcut is exact
    for other in ((1.0, 1.0), (sigma[0] * 2, sigma[1]), (sigma[0], sigma[1] / 2)):
        assert anll(sigma) <= anll(other) + 1e-9
    with pytest.raises(ValueError, match="for the baselines, not the learned '2xi'"):
        fit_baseline_noise(ModelConfig(dataset="round", motion="2xi"), train_ds)


def test_baseline_on_a_cache_without_training_scenes(
    tiny_cache: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A test-only cache (every recording in the test split) cannot fit the noise: a clear error, and
    ``--fit-data`` fits it on another cache instead."""
    test_only = tmp_path / "cache"
    config = PreprocessConfig(dataset="round", stride=10, split=(0.0, 0.0, 1.0))
    prepare(tiny_cache.parent / "raw", test_only, config, workers=1)
    assert len(load_split(test_only, "round", "train")) == 0
    args = ["evaluate", "--baseline", "cv", "--dataset", "round", "--data", str(test_only)]
    assert main([*args, "--timing-scenes", "0"]) == 2
    err = capsys.readouterr().err
    assert "mtpgo evaluate: error: the training split has no scenes" in err and "--fit-data" in err
    assert "Traceback" not in err
    assert main([*args, "--timing-scenes", "0", "--fit-data", str(tiny_cache)]) == 0
    assert "round/cv-rk4 (all)" in capsys.readouterr().out


@pytest.mark.slow
def test_a_shipped_entry_reproduces_its_metadata(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``mtpgo evaluate`` on one shipped checkpoint gives the test metrics of its metadata.

    The entry is the first one tested on the standard data (a corpus entry's test split is the
    corpus's unseen sites, which take longer to build than this test may). Without the standard data
    of ``mtpgo reproduce`` (a clean clone, CI) the test generates that entry's data set under
    ``tmp_path`` from the same seeds.
    """
    entries = read_entries(DEFAULT_STORE)
    standard = sorted(k for k, e in entries.items() if not trained_on_corpus(e))
    assert standard, f"no shipped entry of {DEFAULT_STORE} is tested on the standard data"
    model_id = standard[0]
    dataset = entries[model_id]["dataset"]
    root = DEFAULT_ROOT
    if not (cache_dir(root) / dataset / "test.pt").is_file():
        root = tmp_path / "standard"
        ensure_standard((dataset,), root)
    pt, _ = entry_paths(DEFAULT_STORE, model_id)
    torch.set_num_threads(1)
    again = _cli_metrics(pt, cache_dir(root), tmp_path / "eval.json", capsys)
    for key in METRICS:
        want = entries[model_id]["metrics"][key]
        assert math.isclose(again["metrics"][key], want, rel_tol=1e-5, abs_tol=1e-9), (model_id, key)


def test_store_size_counts_entries_not_the_service_caches(tmp_path: Path) -> None:
    (tmp_path / "round").mkdir()
    (tmp_path / "round" / "2xi-rk4.pt").write_bytes(b"x" * 100)
    (tmp_path / "round" / "2xi-rk4.json").write_bytes(b"{}")
    (tmp_path / ".onnx-cache").mkdir()
    (tmp_path / ".onnx-cache" / "graph.onnx").write_bytes(b"x" * 10_000)
    assert store_size(tmp_path) == 102
