"""ONNX Runtime against eager torch on the service's own runners, for exportable motion x solver pairs.

Tiny models (hidden 8, 2 components, 3 history and 3 future steps: every step of the unrolled graph is
the same, so a short one exercises all of its ops and exports in seconds). The default suite runs a
diagonal of the grid (every motion model once, every exportable solver at least once); the full grid
is ``slow``. The full-size 25-step graph is checked end to end in ``test_e2e.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from mtpgo.models.build import build_model
from mtpgo.models.config import ModelConfig
from mtpgo.models.motion import MOTION_MODELS
from mtpgo.models.solvers import SOLVERS, get_solver
from mtpgo.service.onnx_backend import OnnxRunner, export_rollout, exportable
from mtpgo.service.prepare import PreparedScene, prepare_scene
from mtpgo.service.schemas import SceneInput
from mtpgo.service.torch_backend import TorchRunner
from mtpgo.service.wire_examples import EXAMPLE_HIGHWAY_SCENE, EXAMPLE_REQUEST

EXPORTABLE = tuple(name for name in SOLVERS if get_solver(name).exportable)
MOTIONS = tuple(MOTION_MODELS)
GRID = [(m, s) for m in MOTIONS for s in EXPORTABLE]
DIAGONAL = [(m, EXPORTABLE[i % len(EXPORTABLE)]) for i, m in enumerate(MOTIONS)]
STEPS = 3


def _config(motion: str, solver: str, dataset: str) -> ModelConfig:
    return ModelConfig(
        dataset=dataset,
        motion=motion,
        solver=solver,
        hidden=8,
        components=2,
        history_steps=STEPS,
        horizon=3,
    )


def _scenes(dataset: str) -> list[PreparedScene]:
    """The worked example of the dataset's road type, and a one-agent scene (no edges at all)."""
    scene = SceneInput.model_validate(
        EXAMPLE_HIGHWAY_SCENE if dataset == "highd" else EXAMPLE_REQUEST["scenes"][0]
    )
    alone = scene.model_copy(update={"agents": scene.agents[:1], "target": None})
    return [prepare_scene(scene, 0, dataset, STEPS), prepare_scene(alone, 1, dataset, STEPS)]


def _check_parity(motion: str, solver: str, tmp_path: Path) -> None:
    dataset = "round" if MOTIONS.index(motion) % 2 else "highd"
    torch.manual_seed(0)
    model = build_model(_config(motion, solver, dataset)).eval()
    assert exportable(model)
    path = tmp_path / f"{motion}-{solver}.onnx"
    export_rollout(model, path)
    scenes = _scenes(dataset)
    onnx_out = OnnxRunner(path)(scenes)
    torch_out = TorchRunner(model)(scenes)
    for got, want in zip(onnx_out, torch_out, strict=True):
        np.testing.assert_allclose(got.pi, want.pi, atol=1e-5)
        np.testing.assert_allclose(got.mean, want.mean, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(got.cov, want.cov, rtol=1e-3, atol=1e-5)
        assert np.isfinite(got.cov).all() and got.mean.shape == (
            len(want.mean),
            model.config.components,
            3,
            2,
        )


@pytest.mark.parametrize(("motion", "solver"), DIAGONAL, ids=[f"{m}-{s}" for m, s in DIAGONAL])
def test_onnx_matches_torch(motion: str, solver: str, tmp_path: Path) -> None:
    _check_parity(motion, solver, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize(("motion", "solver"), GRID, ids=[f"{m}-{s}" for m, s in GRID])
def test_onnx_matches_torch_full_grid(motion: str, solver: str, tmp_path: Path) -> None:
    _check_parity(motion, solver, tmp_path)


def test_diagonal_covers_every_motion_and_solver() -> None:
    assert {m for m, _ in DIAGONAL} == set(MOTIONS) and {s for _, s in DIAGONAL} == set(EXPORTABLE)


@pytest.mark.parametrize("solver", SOLVERS)
def test_exportable_only_fixed_step_solvers_with_closed_jacobians(solver: str) -> None:
    closed = build_model(_config("2xi", solver, "round"))
    assert exportable(closed) == (solver in EXPORTABLE)
    assert solver in EXPORTABLE or solver in {"dopri5", "adams"}
    autodiff = build_model(
        ModelConfig(dataset="round", motion="2xi", solver=solver, hidden=8, jacobian="autodiff")
    )
    assert not exportable(autodiff)
