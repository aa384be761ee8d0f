"""A new motion model is one class plus one registry row: a test-only model trains, bounds and is served.

The class below declares its facts, equations and implied inputs; registering it in ``MOTION_MODELS``
(temporarily, with ``monkeypatch``) is all it takes for the CLI's choices, the input bounds, training,
the checkpoint, prediction, the store and ``POST /predict`` to know it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
from _store import assert_served_means_are_the_models, wait_loaded
from fastapi.testclient import TestClient
from torch import Tensor
from typing_extensions import override

from mtpgo.data.cache import load_split
from mtpgo.data.dataset import make_loader
from mtpgo.models.build import load_checkpoint
from mtpgo.models.motion import LEARNED_MOTION_MODELS, MOTION_MODELS, MotionModel
from mtpgo.models.motion.implied import AX, AY, VX, VY, Implied, always
from mtpgo.service.app import create_app
from mtpgo.service.prepare import prepare_scene
from mtpgo.service.schemas import SceneInput
from mtpgo.service.settings import Settings
from mtpgo.service.wire_examples import EXAMPLE_REQUEST
from mtpgo.training.bounds import input_bounds
from mtpgo.training.config import TrainConfig
from mtpgo.training.store import write_entry
from mtpgo.training.trainer import train

NAME = "2xd"


class DragIntegrator(MotionModel):
    """2XI with linear drag: :math:`\\dot v = u - k v`, the inputs are the thrust accelerations."""

    name = NAME
    state_names = ("x", "y", "vx", "vy")
    input_names = ("thrust_x", "thrust_y")
    input_states = ("vx", "vy")
    default_bounds = (50.0, 50.0)
    linear = True
    has_velocity = True
    drag = 0.2  # [1/s]

    @override
    def derivative(self, state: Tensor, u: Tensor, static: Tensor) -> Tensor:
        lead = torch.broadcast_shapes(state.shape[:-1], u.shape[:-1])
        vel = state[..., 2:4].expand(*lead, 2)
        return torch.cat([vel, u.expand(*lead, 2) - self.drag * vel], dim=-1)

    @override
    def state_jacobian(self, state: Tensor, u: Tensor, static: Tensor) -> Tensor:
        jac = torch.zeros(4, 4, dtype=state.dtype, device=state.device)
        jac[0, 2] = jac[1, 3] = 1.0
        jac[2, 2] = jac[3, 3] = -self.drag
        shape = torch.broadcast_shapes(state.shape[:-1], u.shape[:-1])
        return jac.expand(*shape, 4, 4)

    @classmethod
    @override
    def implied_inputs(cls, a: Tensor, b: Tensor, length: Tensor) -> Implied | None:
        return b[:, AX] + cls.drag * b[:, VX], b[:, AY] + cls.drag * b[:, VY], always(length)

    @override
    def initial_state(self, kin: Tensor, static: Tensor) -> Tensor:
        return kin[..., :4]

    @override
    def kinematics(self, state: Tensor, static: Tensor) -> Tensor:
        psi = torch.atan2(state[..., 3], state[..., 2]).unsqueeze(-1)
        return torch.cat([state, state.new_zeros((*state.shape[:-1], 2)), psi], dim=-1)


def test_a_registered_model_trains_bounds_predicts_and_is_served(
    tiny_config: TrainConfig, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setitem(MOTION_MODELS, NAME, DragIntegrator)
    assert LEARNED_MOTION_MODELS[NAME] is DragIntegrator  # the views read the table

    from mtpgo.cli import build_parser

    args = build_parser(["train"]).parse_args(["train", "--dataset", "round", "--motion", NAME])
    assert args.motion == NAME

    train_split = load_split(Path(tiny_config.data), "round", "train")
    bounds = input_bounds(train_split, NAME)
    assert all(0 < b < 50.0 for b in bounds)  # from the data, not the default

    cfg = dataclasses.replace(
        tiny_config, model=dataclasses.replace(tiny_config.model, motion=NAME), epochs=1
    )
    result = train(cfg)
    assert result.best is not None and result.summary["steps"] == 2
    assert result.summary["model_id"] == f"round/{NAME}-rk4"
    assert result.summary["input_bounds"] == pytest.approx(list(bounds))
    assert result.history[-1]["train_kinematics"] > 0  # has_velocity: the speed/yaw term is on

    model, _ = load_checkpoint(result.best)
    assert isinstance(model.motion, DragIntegrator)
    batch = next(iter(make_loader(load_split(Path(cfg.data), "round", "test"), batch_size=2)))
    with torch.no_grad():
        pred = model(batch)
    n, m, h = batch.num_nodes, model.config.components, model.config.horizon
    assert pred.mean.shape == (n, m, h, 2) and pred.cov.shape == (n, m, h, 2, 2)
    assert bool(torch.isfinite(pred.mean).all() and torch.isfinite(pred.cov).all())
    torch.testing.assert_close(pred.pi.sum(-1), torch.ones(n))

    # the store and the service: served like any shipped entry, the same means as the library's
    model_id = f"round/{NAME}-rk4"
    store = tmp_path / "store"
    pt, _ = write_entry(store, model, {"metrics": {"ade": 1.0}, "training": {"data": "test"}})
    assert pt == store / "round" / f"{NAME}-rk4.pt"
    scene_json = dict(EXAMPLE_REQUEST["scenes"][0]) | {"model": model_id}
    settings = Settings(model_store=store, cache_dir=tmp_path / "onnx", backend="torch")
    with TestClient(create_app(settings)) as client:
        wait_loaded(client)
        (info,) = client.get("/models").json()["models"]
        assert (info["id"], info["motion"]) == (model_id, NAME)
        answer = client.post("/predict", json={"scenes": [scene_json], "options": {"decimals": 9}})
    assert answer.status_code == 200, answer.text
    (served,) = answer.json()["scenes"]
    steps = model.config.num_history
    prepared = prepare_scene(SceneInput.model_validate(scene_json), 0, "round", steps, info["road_context"])
    assert_served_means_are_the_models(served, model, prepared)
