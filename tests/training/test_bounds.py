"""Input bounds from the inputs implied by ground-truth trajectories, for every motion model."""

from __future__ import annotations

import math

import pytest
import torch
from torch_geometric.data import Data

from mtpgo.data.dataset import SceneDataset
from mtpgo.models.motion import MOTION_MODELS
from mtpgo.scene import DT, HORIZON_STEPS
from mtpgo.training.bounds import MARGIN, implied_inputs, input_bounds

SPEED, YAW_RATE, ACCEL = 10.0, 0.3, 0.5  # [m/s], [rad/s], [m/s^2] along the path


def _turning_scene() -> Data:
    """One agent on a circle with slowly growing speed (exact kinematics at every future step)."""
    t = (torch.arange(1, HORIZON_STEPS + 1, dtype=torch.float64)) * DT
    v = SPEED + ACCEL * t
    psi = YAW_RATE * t
    vx, vy = v * torch.cos(psi), v * torch.sin(psi)
    ax = ACCEL * torch.cos(psi) - v * YAW_RATE * torch.sin(psi)
    ay = ACCEL * torch.sin(psi) + v * YAW_RATE * torch.cos(psi)
    y = torch.stack([torch.zeros_like(t), torch.zeros_like(t), vx, vy, ax, ay, psi], dim=-1)[None].float()
    return Data(
        x=torch.zeros(1, 15, 9), hist_mask=torch.ones(1, 15, dtype=torch.bool), y=y,
        fut_mask=torch.ones(1, HORIZON_STEPS, dtype=torch.bool), is_target=torch.ones(1, dtype=torch.bool),
        length=torch.tensor([4.5]), width=torch.tensor([1.8]), agent_class=torch.zeros(1, dtype=torch.long),
        track_id=torch.zeros(1, dtype=torch.long), origin=torch.zeros(1, 2, dtype=torch.float64),
        flip=torch.zeros(1, dtype=torch.bool), recording_id=torch.zeros(1, dtype=torch.long),
        frame=torch.zeros(1, dtype=torch.long),
    )  # fmt: skip


DATA = SceneDataset.from_scenes([_turning_scene()], "round")


@pytest.mark.parametrize("motion", list(MOTION_MODELS))
def test_every_motion_model_has_a_bound_rule(motion: str) -> None:
    b1, b2 = input_bounds(DATA, motion)
    if implied_inputs(DATA, motion) is None:
        assert (b1, b2) == tuple(MOTION_MODELS[motion].default_bounds)
    else:
        assert b1 > 0 and b2 > 0


def _const(value: float) -> torch.Tensor:
    return torch.full((HORIZON_STEPS - 1,), value, dtype=torch.float64)


def _speed_mid() -> torch.Tensor:
    t = torch.arange(1, HORIZON_STEPS, dtype=torch.float64) * DT
    return SPEED + ACCEL * (t + 0.5 * DT)


@pytest.mark.parametrize(
    ("motion", "u1", "u2"),
    [
        ("uc", lambda: _const(YAW_RATE), lambda: _const(ACCEL)),
        ("cl", lambda: _speed_mid() * YAW_RATE, lambda: _const(ACCEL)),
        ("ct", lambda: YAW_RATE / _speed_mid(), lambda: _const(ACCEL)),
    ],
)  # fmt: skip
def test_implied_inputs_of_a_known_turn(motion: str, u1: object, u2: object) -> None:
    samples = implied_inputs(DATA, motion)
    assert samples is not None
    assert torch.allclose(samples[0].float(), u1().float(), rtol=2e-3)  # type: ignore[operator]
    # speed differences recover the tangential acceleration (float32 kinematics)
    assert torch.allclose(samples[1].float(), u2().float(), atol=2e-3)  # type: ignore[operator]


def test_integrator_and_steering_inputs() -> None:
    vel, acc = implied_inputs(DATA, "1xi"), implied_inputs(DATA, "2xi")
    assert vel is not None and acc is not None
    assert float(vel[0].abs().max()) == pytest.approx(float(DATA.tensors["y"][0, 1:, 2].abs().max()))
    expected = math.hypot(ACCEL, (SPEED + ACCEL * HORIZON_STEPS * DT) * YAW_RATE)
    assert float(torch.hypot(acc[0], acc[1]).max()) == pytest.approx(expected, rel=1e-4)
    steering = implied_inputs(DATA, "st")
    assert steering is not None
    lr = 0.3 * 4.5  # lf = lr = 0.3 L
    delta = torch.atan(torch.tan(torch.asin(YAW_RATE * lr / _speed_mid())) * 2.0)
    assert torch.allclose(steering[0].float(), delta.float(), rtol=2e-3)


def test_bounds_are_a_margin_over_the_percentile() -> None:
    b1, _ = input_bounds(DATA, "uc", percentile=100.0)
    assert b1 == pytest.approx(MARGIN * YAW_RATE, rel=2e-3)
    with pytest.raises(ValueError, match="percentile"):
        input_bounds(DATA, "uc", percentile=0.0)
    with pytest.raises(ValueError, match="unknown motion model 'zz'; valid motion models: 1xi"):
        implied_inputs(DATA, "zz")
