"""``mtpgo reproduce``'s flags: their defaults are :class:`ReproduceOptions`' own, and they reach it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

import mtpgo.training.reproduce as reproduce_module
from mtpgo.cli import build_parser
from mtpgo.training.paper import grid
from mtpgo.training.reproduce import ReproduceOptions


def _options(monkeypatch: pytest.MonkeyPatch, *flags: str) -> ReproduceOptions:
    seen: list[ReproduceOptions] = []
    monkeypatch.setattr(reproduce_module, "reproduce", lambda options: seen.append(options) or 0)
    args = build_parser(["reproduce"]).parse_args(["reproduce", *flags])
    assert args.func(args) == 0
    return seen[0]


def test_no_flags_give_the_default_options(monkeypatch: pytest.MonkeyPatch) -> None:
    want = ReproduceOptions()
    got = _options(monkeypatch)
    assert dataclasses.replace(got, docs=want.docs) == want  # the CLI's report folder: the checkout's docs/
    assert got.docs.name == "docs" and got.docs.is_absolute()


@pytest.mark.parametrize(("flag", "scenes"), [("64", 64), ("0", None)])
def test_calibration_scenes_reach_the_options(
    flag: str, scenes: int | None, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert _options(monkeypatch, "--calibration-scenes", flag).calibration_scenes == scenes


def test_mode_weight_reaches_the_trainings_and_their_recipe(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    options = _options(monkeypatch, "--mode-weight", "2.5")
    assert options.mode_weight == 2.5
    entry = next(e for e in grid() if e.id == "highd/2xi-rk4")
    config = reproduce_module._train_config(entry, options, tmp_path, tmp_path / "run")
    assert config.mode_weight == 2.5 and config.schedule(8).at(7).mode_weight == 2.5
    assert reproduce_module._recipe(options, fine_tuned=True)["mode_weight"] == 2.5
    assert "mode_weight" not in reproduce_module._recipe(ReproduceOptions(), fine_tuned=False)
