"""ModelConfig validation and serialisation, build_model, checkpoint round trips and failures."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest
import torch

from mtpgo.models.build import (
    CHECKPOINT_VERSION,
    CheckpointError,
    build_model,
    load_checkpoint,
    save_checkpoint,
)
from mtpgo.models.config import ModelConfig
from mtpgo.models.motion import MOTION_MODELS
from mtpgo.models.predictor import MTPGO
from mtpgo.models.random_scenes import random_batch
from mtpgo.models.solvers import SOLVERS
from mtpgo.scene import DATASETS, HISTORY_STEPS

torch.set_num_threads(1)

TINY: dict[str, Any] = {"hidden": 8, "components": 3, "history_steps": 6}


@pytest.mark.parametrize(
    ("key", "valid"),
    [
        ("dataset", DATASETS),
        ("motion", tuple(MOTION_MODELS)),
        ("solver", SOLVERS),
        ("jacobian", ("closed", "autodiff")),
    ],
)
def test_unknown_names_list_the_valid_ones(key: str, valid: tuple[str, ...]) -> None:
    with pytest.raises(ValueError) as err:
        ModelConfig(**{key: "nonsense"})
    assert "'nonsense'" in str(err.value)
    assert all(name in str(err.value) for name in valid)


@pytest.mark.parametrize(
    "bad",
    [{"hidden": 0}, {"components": -1}, {"dt": 0.0}, {"bandwidth": float("nan")}, {"dropout": 1.0},
     {"input_bounds": (1.0,)}, {"input_bounds": (1.0, -2.0)}, {"baseline_noise": (0.0, 1.0)},
     {"feature_scale": (1.0, 2.0)}, {"history_steps": 0}],
)  # fmt: skip
def test_invalid_values_are_rejected(bad: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match=next(iter(bad))):
        ModelConfig(**bad)


def test_config_defaults_and_resolved_values() -> None:
    cfg = ModelConfig()
    assert (cfg.dataset, cfg.motion, cfg.solver, cfg.hidden, cfg.components) == ("round", "2xi", "rk4", 64, 8)
    assert cfg.num_history == HISTORY_STEPS["round"]
    assert ModelConfig(dataset="highd").num_history == HISTORY_STEPS["highd"]
    assert cfg.model_id == "round/2xi-rk4"
    assert len(cfg.scale) == 9


@pytest.mark.parametrize("motion", list(MOTION_MODELS))
def test_baselines_have_one_component(motion: str) -> None:
    cfg = ModelConfig(motion=motion)
    assert cfg.components == (8 if MOTION_MODELS[motion].learnable else 1)
    assert cfg.learnable == MOTION_MODELS[motion].learnable


def test_config_dict_round_trip_through_json() -> None:
    cfg = ModelConfig(
        dataset="highd", motion="st", solver="dopri5", input_bounds=(0.5, 7.0), solver_options={"rtol": 1e-3}
    )
    data = json.loads(json.dumps(cfg.to_dict()))
    assert ModelConfig.from_dict(data) == cfg
    with pytest.raises(ValueError, match="unknown ModelConfig keys"):
        ModelConfig.from_dict({**data, "layers": 3})


def test_build_model_accepts_config_or_dict() -> None:
    cfg = ModelConfig(motion="node1", solver="heun", **TINY)
    a, b = build_model(cfg), build_model(cfg.to_dict())
    assert isinstance(a, MTPGO) and a.config == b.config == cfg
    assert a.solver.name == "heun" and a.motion.name == "node1"
    assert build_model({"motion": "2xi", "input_bounds": [3.0, 4.0]}).motion.bounds.tolist() == [3.0, 4.0]
    with pytest.raises(ValueError, match="unknown solver"):
        build_model({"solver": "rk45"})


@pytest.mark.parametrize("motion", list(MOTION_MODELS))
def test_checkpoint_round_trip_is_bit_exact(motion: str, tmp_path: Path) -> None:
    torch.manual_seed(1)
    model = build_model({"motion": motion, **TINY}).eval()
    with torch.no_grad():  # move every parameter off its initial value
        for p in model.parameters():
            p.add_(0.01 * torch.randn_like(p))
    path = tmp_path / "sub" / "model.pt"
    save_checkpoint(path, model, {"epochs": 3, "metrics": {"ade": 0.5}, "data": ["a", None]})
    loaded, meta = load_checkpoint(path)
    assert meta == {"epochs": 3, "metrics": {"ade": 0.5}, "data": ["a", None]}
    assert not loaded.training
    assert loaded.config == dataclasses.replace(
        model.config, input_bounds=tuple(model.motion.bounds.tolist())
    )
    batch = random_batch(0)
    with torch.no_grad():
        for a, b in zip(model(batch), loaded(batch), strict=True):
            assert torch.equal(a, b)


def test_a_checkpoint_with_a_decoder_key_bias_loads_without_it(tmp_path: Path) -> None:
    # the store's checkpoints were written while the key projection had a bias (it cancels in the
    # attention's softmax, so the predictions are those of the model without it)
    torch.manual_seed(2)
    model = build_model({"motion": "2xi", **TINY}).eval()
    path = tmp_path / "old.pt"
    save_checkpoint(path, model, {})
    raw = torch.load(path, weights_only=True)
    raw["state_dict"]["decoder.key.bias"] = torch.randn(model.config.hidden)
    torch.save(raw, path)
    loaded, _ = load_checkpoint(path)
    assert "decoder.key.bias" not in loaded.state_dict()
    batch = random_batch(0)
    with torch.no_grad():
        for a, b in zip(model(batch), loaded(batch), strict=True):
            assert torch.equal(a, b)


def test_checkpoint_is_plain_and_loads_with_weights_only(tmp_path: Path) -> None:
    model = build_model({"motion": "st", "input_bounds": (0.5, 6.0), **TINY})
    path = tmp_path / "m.pt"
    save_checkpoint(path, model, {"note": "x"})
    raw = torch.load(path, weights_only=True)
    assert raw["format"] == "mtpgo-checkpoint" and raw["version"] == CHECKPOINT_VERSION
    assert raw["input_bounds"] == [0.5, 6.0]
    assert raw["config"]["motion"] == "st" and raw["config"]["input_bounds"] == [0.5, 6.0]
    json.dumps(raw["config"])
    assert all(isinstance(v, torch.Tensor) for v in raw["state_dict"].values())
    assert not (tmp_path / "m.pt.tmp").exists()


def test_default_bounds_are_written_into_the_checkpoint(tmp_path: Path) -> None:
    model = build_model({"motion": "st", **TINY})
    save_checkpoint(tmp_path / "m.pt", model)
    loaded, meta = load_checkpoint(tmp_path / "m.pt")
    assert meta == {}
    assert loaded.config.input_bounds == pytest.approx(MOTION_MODELS["st"].default_bounds)  # float32 buffer


def test_meta_must_be_plain(tmp_path: Path) -> None:
    model = build_model({"motion": "cv", **TINY})
    with pytest.raises(ValueError, match=r"extra_meta\['t'\]"):
        save_checkpoint(tmp_path / "m.pt", model, {"t": torch.zeros(1)})


def _payload(tmp_path: Path) -> dict[str, Any]:
    path = tmp_path / "good.pt"
    save_checkpoint(path, build_model({"motion": "2xi", **TINY}))
    payload: dict[str, Any] = torch.load(path, weights_only=True)
    return payload


@pytest.mark.parametrize(
    ("damage", "problem"),
    [
        (lambda p: {"weights": p["state_dict"]}, "not an mtpgo checkpoint"),
        (lambda p: {k: v for k, v in p.items() if k != "meta"}, "missing entries"),
        (lambda p: {**p, "version": CHECKPOINT_VERSION + 1}, "format version"),
        (lambda p: {**p, "config": {**p["config"], "motion": "warp"}}, "invalid config"),
        (lambda p: {**p, "config": {**p["config"], "hidden": 16}}, "weights do not fit"),
        (lambda p: {**p, "state_dict": {}}, "weights do not fit"),
    ],
)
def test_wrong_checkpoint_contents_raise(tmp_path: Path, damage: Any, problem: str) -> None:
    path = tmp_path / "bad.pt"
    torch.save(damage(_payload(tmp_path)), path)
    with pytest.raises(CheckpointError, match=problem) as err:
        load_checkpoint(path)
    assert str(path) in str(err.value)
    assert isinstance(err.value, ValueError)


def test_corrupt_or_missing_files_raise(tmp_path: Path) -> None:
    good = tmp_path / "good.pt"
    save_checkpoint(good, build_model({"motion": "2xi", **TINY}))
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    for path in (truncated, garbage):
        with pytest.raises(CheckpointError, match="cannot be read") as err:
            load_checkpoint(path)
        assert str(path) in str(err.value)
    with pytest.raises(CheckpointError, match="no such file"):
        load_checkpoint(tmp_path / "absent.pt")


@dataclasses.dataclass
class _Foreign:
    value: int = 1


def test_foreign_pickle_is_refused_by_weights_only(tmp_path: Path) -> None:
    path = tmp_path / "pickle.pt"
    torch.save({"format": "mtpgo-checkpoint", "obj": _Foreign()}, path)
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_checkpoint(path)
