"""Smoke training on real generated data, evaluation of the result, and bit-exact resume."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import pytest
import torch

from mtpgo.data.cache import load_split
from mtpgo.models.build import load_checkpoint
from mtpgo.models.config import ModelConfig
from mtpgo.models.metrics import METRICS
from mtpgo.training.config import TrainConfig
from mtpgo.training.evaluate import evaluate_model
from mtpgo.training.trainer import CSV_COLUMNS, train


def test_smoke_train_then_evaluate(tiny_config: TrainConfig) -> None:
    result = train(tiny_config)
    assert result.finished and result.best is not None
    assert len(result.history) == 2 and result.summary["steps"] == 4
    rows = list(csv.DictReader((tiny_config.out_dir / "metrics.csv").open()))
    assert [int(float(r["epoch"])) for r in rows] == [1, 2]
    assert list(rows[0]) == list(CSV_COLUMNS)
    summary = json.loads((tiny_config.out_dir / "train.json").read_text())
    assert summary["model_id"] == "round/2xi-rk4" and summary["data"]["samples"]["train"] > 0
    model, _ = load_checkpoint(result.best)
    assert model.config.hidden == 8 and model.config.components == 2
    assert tuple(model.motion.bounds.tolist()) == tuple(summary["input_bounds"])
    metrics = evaluate_model(model, load_split(Path(tiny_config.data), "round", "test"))
    for split in ("all", "target"):
        assert all(math.isfinite(metrics[split][k]) for k in METRICS)
        assert metrics[split]["agents"] > 0
    assert metrics["all"]["agents"] >= metrics["target"]["agents"]


def test_resume_after_interruption_is_bit_exact(tiny_config: TrainConfig, tmp_path: Path) -> None:
    straight = train(dataclasses.replace(tiny_config, out=str(tmp_path / "straight")))
    cut = dataclasses.replace(tiny_config, out=str(tmp_path / "cut"), max_steps=3)  # inside epoch 2
    first = train(cut)
    assert not first.finished and first.summary["stopped"] == "max_steps"
    resumed = train(dataclasses.replace(cut, max_steps=None), resume=True)
    assert resumed.finished and resumed.summary["steps"] == straight.summary["steps"] == 4
    a = torch.load(tmp_path / "straight" / "last.pt", weights_only=True)
    b = torch.load(tmp_path / "cut" / "last.pt", weights_only=True)
    for key, value in a["model"].items():
        assert torch.equal(value, b["model"][key]), key
    assert a["progress"]["history"][-1]["val_ade"] == b["progress"]["history"][-1]["val_ade"]


def test_budget_stop_still_keeps_a_validated_best(tiny_config: TrainConfig) -> None:
    result = train(dataclasses.replace(tiny_config, epochs=50, max_minutes=1e-4))
    assert not result.finished and result.summary["stopped"] == "budget"
    assert result.best is not None and result.summary["steps"] == 1


def test_the_plan_is_refitted_to_the_budget_after_every_epoch(tiny_config: TrainConfig) -> None:
    cfg = dataclasses.replace(tiny_config, epochs=100, max_minutes=10.0)  # 600 s
    assert cfg.fit_plan(100, [6.0]) == 100  # 6 s per epoch: 100 fit, capped by epochs
    assert cfg.fit_plan(100, [10.0]) == 60
    ends = [10.0 * (i + 1) for i in range(17)] + [215.0, 260.0, 305.0]  # slowed to 45 s per epoch
    assert cfg.fit_plan(60, ends) == 20 + 6  # at the last 3 epochs' 45 s, the 295 s left fit 6 more
    quick = [50.0, 55.0, 60.0, 65.0, 70.0]  # a slow first epoch (another process), then 5 s per epoch
    assert cfg.fit_plan(60, quick) == 100  # grows back: the 530 s left fit 106 more, capped by epochs
    # but only as far as the loss-schedule phases that have ended stay ended: a plan of 12 ended its
    # blend (and teacher forcing) at 12 // 4 = 3 epochs; after 4, a plan of 20 would restart them
    assert cfg.schedule(12).blend_end == 3 and cfg.schedule(19).blend_end == 4 < cfg.schedule(20).blend_end
    assert cfg.fit_plan(12, quick[:4]) == 19
    assert cfg.fit_plan(40, [30.0 * (i + 1) for i in range(30)]) == 30  # over budget: never below done
    assert dataclasses.replace(cfg, max_minutes=None).fit_plan(100, [1e6]) == 100
    assert cfg.fit_plan(7, []) == 7


def test_fine_tuning_trains_on_the_nll_from_the_first_epoch(tiny_config: TrainConfig) -> None:
    fresh = tiny_config.schedule(40)
    assert fresh.at(0).ewta_k == tiny_config.model.components and fresh.at(0).nll_weight == 0.0
    tuned = dataclasses.replace(tiny_config, teacher_forcing=0.5, init="init.pt").schedule(40)
    for epoch in (0, 5, 39):
        weights = tuned.at(epoch)
        assert weights.ewta_k is None and weights.ewta_weight == 0.0 and weights.nll_weight == 1.0
        assert weights.teacher_forcing == 0.0
    assert weights.kinematics_weight == tiny_config.kinematics_weight


def test_train_config_round_trips_and_reads_the_flat_stored_form(tiny_config: TrainConfig) -> None:
    data = json.loads(json.dumps(tiny_config.to_dict()))
    assert data["model"]["hidden"] == 8 and "hidden" not in data
    assert TrainConfig.from_dict(data) == tiny_config
    # a sidecar's train_config written while TrainConfig copied the model fields (no input_offset yet)
    flat = {k: v for k, v in data.items() if k != "model"} | {
        "dataset": "round", "motion": "st", "solver": "rk4", "hidden": 64, "components": 8, "gnn": "dense",
        "scale_inputs": True,
    }  # fmt: skip
    old = TrainConfig.from_dict(flat)
    assert (old.model.motion, old.model.gnn, old.model.input_offset) == ("st", "dense", False)
    assert old.epochs == tiny_config.epochs
    with pytest.raises(ValueError, match=r"unknown TrainConfig keys \['colour'\]"):
        TrainConfig.from_dict({**data, "colour": 1})
    with pytest.raises(ValueError, match="unknown learned motion model 'cv'"):
        dataclasses.replace(tiny_config, model=ModelConfig(motion="cv"))
    with pytest.raises(ValueError, match="mode_weight must not be negative"):
        dataclasses.replace(tiny_config, mode_weight=-0.5)


def test_the_train_flags_are_the_config_fields(tiny_config: TrainConfig, tmp_path: Path) -> None:
    from mtpgo.cli import build_parser
    from mtpgo.training.cli import _train_config

    def parse(*argv: str) -> TrainConfig:
        cfg: TrainConfig = _train_config(build_parser(["train"]).parse_args(["train", *argv]))
        return cfg

    cfg = parse("--dataset", "highd", "--motion", "uc", "--no-input-offset", "--val-scenes", "0")
    assert (cfg.model.dataset, cfg.model.motion, cfg.model.input_offset) == ("highd", "uc", False)
    assert cfg.val_scenes is None and cfg.out == str(Path("runs") / "highd" / "uc-rk4")
    defaults = TrainConfig(model=cfg.model)
    assert (cfg.epochs, cfg.lr, cfg.bound_percentile) == (
        defaults.epochs,
        defaults.lr,
        defaults.bound_percentile,
    )
    assert cfg.model.gnn == ModelConfig().gnn == "dense"
    path = tmp_path / "cfg.json"
    path.write_text(json.dumps(tiny_config.to_dict()))
    stored = parse("--config", str(path), "--max-steps", "3", "--hidden", "16")
    assert stored == dataclasses.replace(
        tiny_config, max_steps=3, model=dataclasses.replace(tiny_config.model, hidden=16)
    )
    with pytest.raises(ValueError, match="required: --motion"):
        parse("--dataset", "round")
    path.write_text("{")
    with pytest.raises(ValueError, match="--config"):
        parse("--config", str(path))


def test_fine_tuning_starts_from_the_init_weights(tiny_config: TrainConfig, tmp_path: Path) -> None:
    first = train(tiny_config)
    assert first.best is not None
    init, _ = load_checkpoint(first.best)
    # the model asked for has other sizes: the init's network wins, as do its input bounds
    wanted = dataclasses.replace(tiny_config.model, hidden=16, components=4)
    tuned = dataclasses.replace(
        tiny_config, model=wanted, out=str(tmp_path / "tuned"), init=str(first.best), max_steps=1
    )
    result = train(tuned)
    last = torch.load(tmp_path / "tuned" / "last.pt", weights_only=True)
    model, _ = load_checkpoint(result.best or first.best)
    assert model.config.hidden == 8 and model.config.components == 2
    assert tuple(model.motion.bounds.tolist()) == tuple(init.motion.bounds.tolist())
    assert result.summary["train_config"]["init"] == str(first.best)
    # one Adam step from the init moves each weight by at most about lr
    for key, value in init.state_dict().items():
        moved = (last["model"][key].float() - value.float()).abs().max().item()
        assert moved <= 1.5 * tiny_config.lr, key


def test_fine_tuning_refuses_an_init_of_another_motion_model(
    tiny_config: TrainConfig, tmp_path: Path
) -> None:
    first = train(tiny_config)
    other = dataclasses.replace(tiny_config.model, motion="st")
    wrong = dataclasses.replace(tiny_config, model=other, out=str(tmp_path / "st"), init=str(first.best))
    with pytest.raises(ValueError, match=r"'2xi' model, the training wants motion 'st'"):
        train(wrong)


def test_steps_with_a_non_finite_gradient_are_skipped_and_stop_the_run(
    tiny_config: TrainConfig, monkeypatch: pytest.MonkeyPatch
) -> None:
    from mtpgo.models.losses import training_loss as real
    from mtpgo.training import trainer

    def nan_gradient(pi: torch.Tensor, *args: object) -> tuple[torch.Tensor, dict[str, float]]:
        loss, parts = real(pi, *args)  # type: ignore[arg-type]
        total = pi.sum()
        # 0 * sqrt(0): the loss stays finite, its gradient is 0 * inf = NaN in every weight
        return loss + 0.0 * torch.sqrt(total - total.detach()), parts

    monkeypatch.setattr(trainer, "training_loss", nan_gradient)
    monkeypatch.setattr(trainer, "MAX_SKIPPED_IN_A_ROW", 3)
    result = train(tiny_config)
    assert result.summary["stopped"] == "non_finite" and result.summary["skipped_steps"] == 3
    state = torch.load(tiny_config.out_dir / "last.pt", weights_only=True)["model"]
    assert all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point())
