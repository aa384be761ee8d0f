"""The corpus: split by site, held-out traffic on the training sites only, new sites in the test sets."""

from __future__ import annotations

import json
from importlib import metadata
from pathlib import Path

import pytest
import torch

from mtpgo.cli import main
from mtpgo.data import corpus as corpus_mod
from mtpgo.data.cache import load_manifest, split_recordings
from mtpgo.data.corpus import (
    CORPUS,
    CORPUS_CONTEXT,
    CORPUS_SETS,
    TRAIN_SPLIT,
    CorpusPart,
    build_corpus,
    corpus_cache,
)
from mtpgo.models.build import build_model, load_checkpoint
from mtpgo.models.config import ModelConfig
from mtpgo.training.generalisation import score_store
from mtpgo.training.reproduce import ReproduceOptions, reproduce
from mtpgo.training.store import read_entry, update_sidecar, write_entry


def test_standard_corpus_size_and_seeds() -> None:
    """>= 60 training sites and >= 2 h per road type; every test set draws its own sites."""
    for dataset, parts in CORPUS.items():
        assert set(parts) == set(CORPUS_SETS)
        train = parts["train"]
        assert train.sites >= 60 and train.sites * train.minutes >= 120.0, dataset
        assert train.split == TRAIN_SPLIT and TRAIN_SPLIT[2] == 0.0  # no test split of the training sites
        assert parts["heldout"].seed == train.seed and parts["heldout"].traffic_seed != train.seed
        assert len({parts[n].seed for n in ("train", "unseen", "ood", "calib")}) == 4
        assert parts["ood"].family.endswith("-out") and not parts["unseen"].family.endswith("-out")
        assert parts["calib"].family == train.family and parts["calib"].sites >= 40  # many sites
    with pytest.raises(ValueError, match="unknown corpus set 'val'"):
        corpus_cache(Path("x"), "val")


def test_recordings_of_older_ranges_are_generated_again(tmp_path: Path) -> None:
    from dataclasses import asdict

    from mtpgo.data.synth.sites import SITE_FAMILIES

    assert corpus_mod._stale_ranges(tmp_path, "highway")  # no recordings
    ranges = json.loads(json.dumps(asdict(SITE_FAMILIES["highway"].ranges)))
    (tmp_path / "synth.json").write_text(json.dumps({"ranges": ranges}))
    assert not corpus_mod._stale_ranges(tmp_path, "highway")
    del ranges["on_ramp_probability"]  # a corpus drawn before the ramps
    (tmp_path / "synth.json").write_text(json.dumps({"ranges": ranges}))
    assert corpus_mod._stale_ranges(tmp_path, "highway")


def test_heldout_sites_are_the_train_split() -> None:
    train = CORPUS["round"]["train"]
    ids = corpus_mod._train_sites("round", train)
    split = split_recordings(range(train.sites), train.split, corpus_mod.SPLIT_SEED)
    assert ids == split["train"] and not set(ids) & set(split["val"]) and len(ids) == 51


def _tiny(monkeypatch: pytest.MonkeyPatch) -> None:
    parts = {
        "train": CorpusPart("roundabout", 3, 0.3, 7, split=TRAIN_SPLIT),
        "heldout": CorpusPart("roundabout", 3, 0.3, 7, traffic_seed=8),
        "unseen": CorpusPart("roundabout", 2, 0.3, 9),
        "ood": CorpusPart("roundabout-out", 2, 0.3, 10),
        "calib": CorpusPart("roundabout", 2, 0.3, 11),
    }
    monkeypatch.setitem(CORPUS, "round", parts)


@pytest.mark.slow
def test_tiny_corpus_end_to_end(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Twelve 18-second roundabout recordings: build, cache hit, leave-site-out facts, evaluate --corpus."""
    torch.set_num_threads(1)
    _tiny(monkeypatch)
    facts = build_corpus(tmp_path, ("round",), workers=1)
    synth = {n: json.loads((tmp_path / "raw" / n / "round" / "synth.json").read_text()) for n in CORPUS_SETS}
    params = {n: {r["recordingId"]: r["parameters"] for r in s["recordings"]} for n, s in synth.items()}
    assert {s["sumo"] for s in synth.values()} == {metadata.version("eclipse-sumo")}
    split = load_manifest(corpus_cache(tmp_path, "train"), "round")["recordings"]  # type: ignore[index]
    assert len(split["train"]) == 2 and len(split["val"]) == 1 and split["test"] == []
    # heldout: the train split's sites exactly, with other traffic
    assert sorted(params["heldout"]) == split["train"]
    for rid in split["train"]:
        assert params["heldout"][rid] == params["train"][rid]
    assert [r["seed"] for r in synth["heldout"]["recordings"]] != [
        r["seed"] for r in synth["train"]["recordings"] if r["recordingId"] in split["train"]
    ]
    # unseen, ood and calib: sites of their own; ood outside the training ranges
    train_sites = list(params["train"].values())
    assert all(p not in train_sites for n in ("unseen", "ood", "calib") for p in params[n].values())
    assert all(p not in list(params["unseen"].values()) for p in params["calib"].values())
    assert all(len(p["arm_angles"]) == 7 and p["diameter"] >= 65 for p in params["ood"].values())
    for name in CORPUS_SETS:
        sites = json.loads((corpus_cache(tmp_path, name) / "round" / "sites.json").read_text())
        assert sites == {str(r["recordingId"]): r["site"] for r in synth[name]["recordings"]}
        assert facts["round"][name]["minutes"] == pytest.approx(0.3 * len(sites), abs=0.01)
    samples = facts["round"]["unseen"]["samples"]
    assert samples["train"] == samples["val"] == 0 and samples["test"] > 0
    # a second build is a cache hit: nothing simulated again
    stamp = (tmp_path / "raw" / "train" / "round" / "synth.json").stat().st_mtime_ns
    assert build_corpus(tmp_path, ("round",), workers=1) == facts
    assert (tmp_path / "raw" / "train" / "round" / "synth.json").stat().st_mtime_ns == stamp
    # evaluate --corpus: the baseline fitted on the corpus's train set, scored on every test set
    out = tmp_path / "cv.json"
    args = [
        "evaluate",
        "--baseline",
        "ctrv",
        "--dataset",
        "round",
        "--corpus",
        str(tmp_path),
        "--json",
        str(out),
    ]
    assert main(args) == 0
    assert "round/ctrv-rk4 unseen (all)" in capsys.readouterr().out
    result = json.loads(out.read_text())
    assert set(result["test_sets"]) == {"heldout", "unseen", "ood"}
    assert result["test_sets"]["unseen"]["scenes"] == samples["test"]
    assert all(v["metrics"]["ade"] > 0 for v in result["test_sets"].values())
    # the corpus's roundabouts are in the ring context, their ring from the generator's site
    manifest = load_manifest(corpus_cache(tmp_path, "unseen"), "round") or {}
    assert manifest["context"] == CORPUS_CONTEXT["round"] == "ring"
    for rid, road in manifest["roads"].items():
        site = json.loads((corpus_cache(tmp_path, "unseen") / "round" / "sites.json").read_text())[rid]
        assert road["0"]["inner_radius"] == pytest.approx(site["innerRadius"])
    # reproduce --train-corpus: trained on the training sites, tested on the unseen ones
    store = tmp_path / "store"
    opts = ReproduceOptions(
        store=store,
        runs=tmp_path / "runs",
        docs=tmp_path / "docs",
        data_root=tmp_path / "standard",
        corpus=tmp_path,
        train_corpus=True,
        entries=("round/cv-rk4", "round/2xi-rk4"),
        max_steps=2,
        val_scenes=16,
        epoch_scenes=32,
        timing_scenes=0,
        calibration_scenes=64,  # the whole fit, on fewer agents
    )
    assert reproduce(opts) == 0
    for model_id in opts.entries:
        sidecar = read_entry(store, model_id) or {}
        assert sidecar["training"]["data"]["source"] == "corpus"
        assert sidecar["evaluation"]["scenes"] == samples["test"]  # the unseen sites are its test split
        assert set(sidecar["test_sets"]) == {"heldout", "unseen", "ood"}
    learned, _ = load_checkpoint(store / "round" / "2xi-rk4.pt")
    assert learned.config.road_context == "ring"
    assert not (tmp_path / "standard").exists()  # the standard data sets were not needed
    assert reproduce(opts) == 0  # and a second run finds both done
    # --score-corpus: an entry without results is scored; a paper-context roundabout model is not
    update_sidecar(store, "round/cv-rk4", {"test_sets": None})
    paper = build_model(ModelConfig(dataset="round", motion="2xi", solver="heun", hidden=8, components=2))
    write_entry(store, paper, {"metrics": {"ade": 1.0}})
    assert score_store(store, tmp_path) == ["round/cv-rk4"]
    assert set((read_entry(store, "round/cv-rk4") or {})["test_sets"]) == {"heldout", "unseen", "ood"}
    assert "test_sets" not in (read_entry(store, "round/2xi-heun") or {})
