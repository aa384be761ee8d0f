"""A tiny real data set for the training tests: SUMO roundabout recordings from ``mtpgo data synth``'s
generator, prepared by ``mtpgo data prepare``'s :func:`prepare`, built once per session."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from mtpgo.data.cache import prepare
from mtpgo.data.preprocess import PreprocessConfig
from mtpgo.data.synth.generate import synthesize
from mtpgo.data.synth.scenarios import get_scenario
from mtpgo.models.config import ModelConfig
from mtpgo.training.config import TrainConfig

TINY_MODEL = ModelConfig(dataset="round", motion="2xi", hidden=8, components=2)
TINY_TRAINING = {"batch_size": 4, "epoch_scenes": 8, "val_scenes": 8, "lr": 1e-3}


@pytest.fixture(scope="session")
def tiny_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Scene cache root of 3 one-minute-third roundabout recordings (one per split)."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("tiny_round")
    synthesize(get_scenario("roundabout"), 1.0, 7, root / "raw", recordings=3, workers=1)
    prepare(root / "raw", root / "cache", PreprocessConfig(dataset="round", stride=10), workers=1)
    return root / "cache"


@pytest.fixture
def tiny_config(tiny_cache: Path, tmp_path: Path) -> TrainConfig:
    """A two-epoch, two-steps-per-epoch training run of a tiny 2XI model."""
    return TrainConfig(
        model=TINY_MODEL, data=str(tiny_cache), out=str(tmp_path / "run"), epochs=2, threads=1,
        **TINY_TRAINING,  # type: ignore[arg-type]
    )  # fmt: skip
