"""Fitting calibration on a real (tiny) val split: means untouched, checkpoints and store entries
rewritten consistently, and ``mtpgo calibrate`` on both."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import torch

from mtpgo.cli import main
from mtpgo.data.cache import load_split
from mtpgo.models.build import build_model, load_checkpoint, save_checkpoint
from mtpgo.models.config import ModelConfig
from mtpgo.models.predictor import MTPGO
from mtpgo.training.calibrate import calibrate_store_entry, fit_model_calibration
from mtpgo.training.evaluate import evaluate_model, full_evaluation
from mtpgo.training.store import read_entry, write_entry


def _model() -> MTPGO:
    torch.manual_seed(0)  # untrained: its covariances are far off, so the fit has work to do
    return build_model(ModelConfig(dataset="round", motion="2xi", hidden=8, components=2)).eval()


def test_calibration_does_not_move_the_means(tiny_cache: Path) -> None:
    model = _model()
    model.calibration = fit_model_calibration(model, load_split(tiny_cache, "round", "val"))
    assert model.calibration.fitted and model.calibration.coverage["split"] == "val"
    assert model.calibration.fitted_on["anll_after"] < model.calibration.fitted_on["anll_before"]
    out = evaluate_model(model, load_split(tiny_cache, "round", "test"), uncertainty=True)
    cal, raw = out["all"], out["all_uncalibrated"]
    for key in ("ade", "fde", "mr", "apde", "agents", "final_agents"):
        assert cal[key] == raw[key], key
    assert cal["anll"] != raw["anll"]
    unc = out["uncertainty"]
    for key in ("min_ade_1", "min_fde_1", "min_fde_6", "min_ade_8"):
        assert unc["calibrated"][key] == pytest.approx(unc["uncalibrated"][key], rel=1e-12), key
    assert unc["calibrated"]["min_ade_1"] == pytest.approx(cal["ade"], rel=1e-5)
    assert unc["calibrated"]["hpd95"] != unc["uncalibrated"]["hpd95"]


def test_store_entry_is_rewritten_by_the_store_writer(tiny_cache: Path, tmp_path: Path) -> None:
    model, store = _model(), tmp_path / "store"
    old = full_evaluation(model, tiny_cache, timing_scenes=0)
    write_entry(store, model, {**old, "training": {"seconds": 1.0}, "inference": {"mean_ms": 3.0}})
    entry = calibrate_store_entry(store, "round/2xi-rk4", tiny_cache)
    pt = store / "round" / "2xi-rk4.pt"
    assert entry["sha256"] == hashlib.sha256(pt.read_bytes()).hexdigest()
    assert entry["training"] == {"seconds": 1.0} and entry["inference"] == {"mean_ms": 3.0}  # kept
    block = entry["calibration"]
    assert block["method"] != "identity" and block["fitted_on"]["split"] == "val"
    assert set(block["coverage"]) == {"split", "before", "after"}
    assert block["evaluated_on"]["split"] == "test"
    assert entry["metrics"]["ade"] == pytest.approx(old["metrics"]["ade"], rel=1e-9)
    loaded, meta = load_checkpoint(pt)
    assert loaded.calibration.to_dict() == {k: v for k, v in block.items() if k != "evaluated_on"}
    assert meta["calibration"] == block  # checkpoint meta and sidecar agree
    with pytest.raises(ValueError, match="no store entry"):
        calibrate_store_entry(store, "round/st-rk4", tiny_cache)


def test_cli_calibrates_a_checkpoint(
    tiny_cache: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "m.pt"
    save_checkpoint(path, _model(), {"note": "kept"})
    out = tmp_path / "calibrated.pt"
    assert main(["calibrate", str(path), "--data", str(tiny_cache), "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    model, meta = load_checkpoint(out)
    assert model.calibration.to_dict() == printed and meta == {"note": "kept"}
    assert not load_checkpoint(path)[0].calibration.fitted  # --out leaves the input alone
    assert main(["evaluate", str(out), "--data", str(tiny_cache), "--timing-scenes", "0"]) == 0
    table = capsys.readouterr().out
    assert (
        "(all, raw)" in table and "uncertainty (all agents; calibration: T " in table and "HPD 95 %" in table
    )
    assert main(["calibrate", "--data", str(tiny_cache)]) == 2
    store = tmp_path / "store"
    write_entry(store, _model(), {"training": {}})
    assert (
        main(["calibrate", "--store", str(store), "--entry", "round/2xi-rk4", "--data", str(tiny_cache)]) == 0
    )
    entry = read_entry(store, "round/2xi-rk4")
    assert entry is not None and entry["calibration"]["method"] != "identity"


def test_corpus_entry_is_fitted_on_training_sites_and_tested_on_unseen_ones(
    tiny_cache: Path, tmp_path: Path
) -> None:
    corpus = tmp_path / "corpus"
    for part in ("train", "unseen", "heldout", "calib"):  # laid out as `mtpgo data corpus` writes it
        (corpus / "cache").mkdir(parents=True, exist_ok=True)
        (corpus / "cache" / part).symlink_to(tiny_cache, target_is_directory=True)
    model, store = _model(), tmp_path / "store"
    old = full_evaluation(model, corpus / "cache" / "unseen", timing_scenes=0)
    training = {"data": {"source": "corpus", "test_set": "unseen"}}
    stale = {"unseen": {"metrics": {"ade": -1.0}, "metrics_target": {}, "scenes": 0}}
    write_entry(store, model, {**old, "training": training, "test_sets": stale})
    with pytest.raises(ValueError, match="trained on the corpus: give the corpus folder"):
        calibrate_store_entry(store, "round/2xi-rk4", tiny_cache)
    entry = calibrate_store_entry(store, "round/2xi-rk4", tiny_cache, corpus=corpus)
    sets = entry["test_sets"]
    assert set(sets) == {"unseen", "heldout"}  # the tiny corpus has no out-of-range set
    assert sets["unseen"]["metrics"] == entry["metrics"]  # its own test split, scored once
    assert sets["unseen"]["metrics"]["ade"] == pytest.approx(old["metrics"]["ade"], rel=1e-9)
    assert sets["heldout"]["metrics"]["anll"] == pytest.approx(entry["metrics"]["anll"], rel=1e-9)
    fitted_on = entry["calibration"]["fitted_on"]  # on the calibration sites: the calib set's scenes
    assert fitted_on["split"] == "calib"
    assert fitted_on["split_scenes"] == len(load_split(corpus / "cache" / "calib", "round", "test"))


def test_a_corpus_without_calibration_sites_calibrates_on_its_val_sites(
    tiny_cache: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from mtpgo.data.corpus import calibration_split

    corpus = tmp_path / "corpus"
    (corpus / "cache").mkdir(parents=True)
    (corpus / "cache" / "train").symlink_to(tiny_cache, target_is_directory=True)
    assert calibration_split(corpus, "round") == (corpus / "cache" / "train", "val", "val")
    assert "no calib sites of round" in caplog.text
    (corpus / "cache" / "calib").symlink_to(tiny_cache, target_is_directory=True)
    assert calibration_split(corpus, "round") == (corpus / "cache" / "calib", "test", "calib")
