"""The paper's grid, the targets check, the timing summary and the generated report."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from mtpgo.models.motion import LEARNED_MOTION_MODELS
from mtpgo.training.paper import BASELINES, PAPER_TABLE2, PAPER_TABLE3, TABLE3_MOTIONS, TABLE3_SOLVERS, grid
from mtpgo.training.report import check_targets, results_markdown
from mtpgo.training.timing import summarize_times


@pytest.mark.parametrize("motion", [*LEARNED_MOTION_MODELS, *BASELINES])
@pytest.mark.parametrize("dataset", ["highd", "round"])
def test_table2_has_every_motion_model_with_rk4(dataset: str, motion: str) -> None:
    ids = [e.id for e in grid("table2")]
    assert f"{dataset}/{motion}-rk4" in ids
    assert ((dataset, motion) in PAPER_TABLE2) == (motion not in ("ctrv", "ctra"))  # not in the paper


def test_grid_order_and_table3() -> None:
    ids = [e.id for e in grid()]
    assert len(ids) == len(set(ids)) == 2 * (len(LEARNED_MOTION_MODELS) + len(BASELINES)) + 3 * 5
    learned = [i for i in ids if not any(f"/{b}-" in i for b in BASELINES)]
    assert learned[:4] == ["round/2xi-rk4", "round/st-rk4", "round/node2-rk4", "round/1xi-rk4"]
    assert learned[4:8] == ["highd/2xi-rk4", "highd/st-rk4", "highd/node2-rk4", "highd/1xi-rk4"]
    t3 = {e.id for e in grid("table3")}
    assert t3 == {f"round/{m}-{s}" for m in TABLE3_MOTIONS for s in TABLE3_SOLVERS}
    assert set(PAPER_TABLE3) == {(m, s) for m in TABLE3_MOTIONS for s in TABLE3_SOLVERS}
    with pytest.raises(ValueError, match="unknown table 'table4'"):
        grid("table4")


def _entry(dataset: str, motion: str, ade: float, fde: float, mr: float) -> dict[str, Any]:
    metrics = {"ade": ade, "fde": fde, "mr": mr, "apde": ade, "anll": 1.0, "fnll": 2.0, "agents": 10.0}
    return {
        "id": f"{dataset}/{motion}-rk4",
        "dataset": dataset,
        "motion": motion,
        "solver": "rk4",
        "metrics": metrics,
    }


def _store(learned_ade: float, learned_mr: float) -> dict[str, dict[str, Any]]:
    rows = [_entry("round", "cv", 3.0, 9.0, 0.9), _entry("round", "ca", 4.0, 12.0, 0.95)]
    rows += [_entry("round", "2xi", learned_ade, 3.0, learned_mr), _entry("round", "st", 1.5, 4.0, 0.5)]
    return {r["id"]: r for r in rows}


def test_targets_pass_and_fail_with_numbers() -> None:
    ok = check_targets(_store(0.9, 0.3))
    assert (
        "rounD (synthetic): all 2 learned models in the store beat CV and CA on ADE, FDE, MR "
        "(tested on held-out recordings of the training site): met" in ok[1]
    )
    assert "best learned ADE 0.900 (round/2xi-rk4) vs CV 3.000 (ratio 0.300, target ≤ 0.333): met" in ok[2]
    assert ok[0].startswith("- highD (synthetic): not checkable yet")
    bad = check_targets(_store(1.1, 0.95))
    assert "NOT met: round/2xi-rk4 MR 0.950 ≥ 0.900" in bad[1]
    assert "ratio 0.367" in bad[2] and bad[2].endswith("NOT met")


def test_targets_compare_only_entries_tested_on_the_same_kind_of_split() -> None:
    store = _store(0.9, 0.3)
    corpus = {"training": {"data": {"source": "corpus", "test_set": "unseen"}}}
    for mid in ("round/cv-rk4", "round/ca-rk4", "round/2xi-rk4"):
        store[mid] |= corpus
    store["round/2xi-rk4"]["metrics"] = store["round/2xi-rk4"]["metrics"] | {"ade": 2.0}
    lines = check_targets(store)
    assert "all 1 learned model in" in lines[1] and "(tested on unseen sites; 1 entry tested" in lines[1]
    assert "best learned ADE 2.000 (round/2xi-rk4)" in lines[2]  # st (own site, ADE 1.5) left out


def test_summarize_times() -> None:
    out = summarize_times([1.0, 2.0, 3.0, 4.0], [2, 2, 4, 4])
    assert out["mean_ms"] == pytest.approx(2.5)
    half = 1.96 * (5.0 / 3.0) ** 0.5 / 2.0
    assert out["ci95_ms"] == pytest.approx([2.5 - half, 2.5 + half])
    assert out["per_agent_ms"] == pytest.approx(10.0 / 12.0)
    with pytest.raises(ValueError, match="one agent count per time"):
        summarize_times([1.0], [])


def test_results_markdown_from_an_empty_store(tmp_path: Path) -> None:
    text = results_markdown(tmp_path / "store", tmp_path / "data", [])
    assert "0 of 41 grid entries" in text
    assert "| 2XI | not trained (0.28) |" in text  # highD row beside the paper's ADE
    assert "| CTRA | not trained (—) |" in text  # not in the paper
    assert "## Generalisation to unseen sites\n\nNot evaluated yet" in text
    assert "| ST ef | not trained (1.82) |" in text
    assert "round/2xi-rk4" in text.split("## Missing")[1]


def test_training_table_says_which_models_predict_inputs_relative_to_t0(tmp_path: Path) -> None:
    from mtpgo.models.build import build_model, save_checkpoint
    from mtpgo.training.report import _offset

    store = tmp_path / "store"
    old = build_model({"motion": "1xi", "hidden": 8, "components": 2, "input_offset": False})
    save_checkpoint(store / "round" / "1xi-rk4.pt", old)
    sidecar_only = {"motion": "1xi", "checkpoint": "round/1xi-rk4.pt"}  # written before model_config
    assert _offset(sidecar_only, store) == "off"
    new = {
        "motion": "2xi",
        "checkpoint": "x.pt",
        "model_config": build_model({"motion": "2xi"}).config.to_dict(),
    }
    assert _offset(new, store) == "on"
    legacy = {"motion": "2xi", "checkpoint": "x.pt", "model_config": {"motion": "2xi"}}  # no field: off
    assert _offset(legacy, store) == "off"
    assert _offset({"motion": "3xi", "checkpoint": "x.pt"}, store) == "—"  # no such inputs
    assert _offset({"motion": "cv", "checkpoint": "x.pt"}, store) == "—"
    node2 = {
        "motion": "node2",
        "checkpoint": "x.pt",
        "model_config": {"motion": "node2", "input_offset": True},
    }
    assert _offset(node2, store) == "on"
    assert _offset({"motion": "1xi", "checkpoint": "missing.pt"}, store) == "?"
    stored_node1 = {  # a sidecar written while ModelConfig had node_origin
        "motion": "node1",
        "checkpoint": "x.pt",
        "model_config": {"motion": "node1", "input_offset": True, "node_origin": "frame"},
    }
    assert _offset(stored_node1, store) == "on"
    frame = {
        "motion": "node1",
        "checkpoint": "x.pt",
        "model_config": build_model({"motion": "node1"}).config.to_dict(),
    }
    assert _offset(frame, store) == "on"


@pytest.mark.parametrize("offset", [True, False])
def test_reproduce_passes_input_offset_to_its_trainings(offset: bool, tmp_path: Path) -> None:
    from mtpgo.cli import build_parser
    from mtpgo.training.reproduce import ReproduceOptions, _train_command

    args = build_parser(["reproduce"]).parse_args(["reproduce", *([] if offset else ["--no-input-offset"])])
    assert args.input_offset is offset
    entry = next(e for e in grid() if e.id == "round/2xi-heun")
    cmd = _train_command(entry, ReproduceOptions(input_offset=offset), tmp_path / "cache", tmp_path / "run")
    assert cmd[1:4] == ["-m", "mtpgo.cli", "train"]
    assert "--no-calibrate" in cmd  # reproduce fits the calibration itself, on its calibration scenes
    model = _parsed_train_config(cmd).model
    assert model.input_offset is offset and (model.motion, model.solver) == ("2xi", "heun")


def test_reproduce_passes_its_epoch_cap_to_its_trainings(tmp_path: Path) -> None:
    from mtpgo.cli import build_parser
    from mtpgo.training.reproduce import ReproduceOptions, _recipe, _train_command

    args = build_parser(["reproduce"]).parse_args(["reproduce", "--epochs", "240", "--budget", "90"])
    assert (args.epochs, args.budget) == (240, 90.0)
    entry = next(e for e in grid() if e.id == "round/2xi-rk4")
    opts = ReproduceOptions(epochs=240, budget_minutes=90.0)
    train = _parsed_train_config(_train_command(entry, opts, tmp_path / "cache", tmp_path / "run"))
    assert (train.epochs, train.max_minutes, train.threads) == (240, 90.0, 1)
    assert train.out == str(tmp_path / "run") and train.data == str(tmp_path / "cache")
    assert _recipe(opts, fine_tuned=False)["epochs"] == 240
    assert (_recipe(opts, False)["lr"], _recipe(opts, True)["lr"]) == (opts.lr, opts.init_lr)
    plain = _train_command(entry, ReproduceOptions(resume=True), tmp_path, tmp_path / "plain")
    assert plain[-1] == "--resume" and _parsed_train_config(plain).epochs == 100


def _parsed_train_config(cmd: list[str]) -> Any:
    """The TrainConfig that ``mtpgo train`` builds from the command line ``cmd``."""
    from mtpgo.cli import build_parser
    from mtpgo.training.cli import _train_config

    return _train_config(build_parser(cmd[3:]).parse_args(cmd[3:]))


def test_training_table_says_what_a_fine_tuning_started_from() -> None:
    from mtpgo.training.report import _started_from

    assert _started_from({"steps": 10}) == "—"
    standard = {"model_id": "highd/uc-rk4", "data": {"spec": {}}, "seconds": 1202.1, "steps": 1339}
    assert _started_from({"init": standard}) == "20 min, 1339 steps (standard site)"
    twice = {"data": {"source": "corpus"}, "seconds": 600.0, "steps": 32, "init": standard}
    assert _started_from({"init": twice}) == "10 min, 32 steps (corpus), itself fine-tuned"


def test_reproduce_starts_a_fine_tuning_from_the_stored_checkpoint(tmp_path: Path) -> None:
    import json

    from mtpgo.cli import build_parser
    from mtpgo.models.build import build_model
    from mtpgo.training.reproduce import ReproduceOptions, _take_init, _train_command
    from mtpgo.training.store import write_entry

    args = build_parser(["reproduce"]).parse_args(
        ["reproduce", "--init-from-store", "--retrain", "--init-lr", "2e-4"]
    )
    assert args.init_from_store and args.retrain and args.init_lr == 2e-4
    store, run = tmp_path / "store", tmp_path / "run"
    entry = next(e for e in grid() if e.id == "round/2xi-rk4")
    opts = ReproduceOptions(store=store, init_from_store=True)
    run.mkdir()
    _take_init(entry, opts, run)  # nothing in the store: a fresh start
    fresh = _parsed_train_config(_train_command(entry, opts, tmp_path / "cache", run))
    assert fresh.init is None and fresh.lr == opts.lr
    model = build_model({"motion": "2xi", "hidden": 8, "components": 2})
    write_entry(store, model, {"training": {"seconds": 60.0, "steps": 7, "data": {"source": "corpus"}}})
    _take_init(entry, opts, run)
    assert (run / "init.pt").is_file()
    assert json.loads((run / "init.json").read_text())["steps"] == 7
    tuned = _parsed_train_config(_train_command(entry, opts, tmp_path / "cache", run))
    assert tuned.init == str(run / "init.pt") and tuned.lr == opts.init_lr != opts.lr
