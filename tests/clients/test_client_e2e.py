"""End to end: the README's ``mtpgo serve`` on loopback with real tiny checkpoints, driven by the SDK.

The server is a subprocess on a free 127.0.0.1 port serving a store written by ``tests/_store.py``. Its
predictions are checked against a direct library call on the same scene (``build_scene`` + the model
from ``load_checkpoint`` + ``SceneFrame.to_world``). The torch backend runs by default; the ONNX backend
(an export of each model at start-up, tens of seconds here) is marked slow.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from _store import running_cli_server, write_store
from mtpgo_client import (
    AsyncClient,
    Client,
    HighwayRoad,
    NotFoundError,
    RequestTooLargeError,
    RoundaboutRoad,
    SceneInput,
    UnprocessableEntityError,
    scene_from_arrays,
)

from mtpgo import data as lib
from mtpgo.collate import collate_batch
from mtpgo.models.build import load_checkpoint
from mtpgo.scene import DT, HISTORY_STEPS

torch.set_num_threads(1)

MODELS = ("highd/2xi-rk4", "round/ct-heun")
ATOL = {"torch": 1e-4, "onnx": 2e-3}  # m; the ONNX graph computes in float32 in another op order


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return write_store(tmp_path_factory.mktemp("store"), MODELS)


@pytest.fixture(scope="module", params=["torch", pytest.param("onnx", marks=pytest.mark.slow)])
def backend(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture(scope="module")
def server(store: dict[str, Path], backend: str) -> Iterator[str]:
    root = next(iter(store.values())).parent
    with running_cli_server(root, env={"MTPGO_BACKEND": backend}, timeout_s=600) as url:
        yield url


@pytest.fixture
def client(server: str) -> Iterator[Client]:
    with Client(server, max_retries=0, timeout=60) as c:
        yield c


def _states(x0: float, y0: float, vx: float, vy: float, steps: int) -> np.ndarray:
    """(steps, 7) constant-velocity kinematics [x, y, vx, vy, ax, ay, psi] at 0.2 s, world frame."""
    k = np.arange(steps) - (steps - 1)
    x, y = x0 + vx * DT * k, y0 + vy * DT * k
    return np.stack(
        [x, y, *np.broadcast_to([[vx], [vy], [0.0], [0.0], [math.atan2(vy, vx)]], (5, steps))], -1
    )


def _scene(states: np.ndarray, road: HighwayRoad | RoundaboutRoad, scene_id: str) -> SceneInput:
    """A y-up scene of ``states`` (N, T, 7) on the grid ending at t0 = 100 s, full states sent."""
    t = np.round(100.0 + DT * (np.arange(states.shape[1]) - states.shape[1] + 1), 6)
    return scene_from_arrays(
        t,
        states[..., :2],
        road=road,
        lengths=4.5,
        widths=1.8,
        velocities=states[..., 2:4],
        accelerations=states[..., 4:6],
        headings=states[..., 6],
        scene_id=scene_id,
    )


HIGHWAY_STATES = np.stack([_states(100.0, -5.6, 30.0, 0.0, 10), _states(80.0, -9.4, 25.0, 0.3, 10)])
HIGHWAY = _scene(
    HIGHWAY_STATES,
    HighwayRoad(type="highway", lane_markings=[-3.75, -7.5, -11.25], driving_direction=2),
    "hw",
)
ROUND_STATES = np.stack(
    [
        _states(60.0, -40.0, 6.0, -1.5, 15),
        _states(95.0, -60.0, -4.0, 3.0, 15),
        _states(81.0, -25.0, 5.0, 0.0, 15),
    ]
)
ROUNDABOUT = _scene(ROUND_STATES, RoundaboutRoad(type="roundabout", centre=(81.0, -47.0)), "rb")


def library_prediction(path: Path, scene: SceneInput, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, M) weights and (N, M, 25, 2) world means of the checkpoint on ``states``, no service involved."""
    model, _ = load_checkpoint(path)
    road: lib.Road
    if isinstance(scene.road, HighwayRoad):
        road = lib.HighwayRoad(list(scene.road.lane_markings), scene.road.driving_direction)
    else:
        road = lib.RoundaboutRoad(scene.road.centre)
    agents = [
        lib.AgentHistory(s, np.ones(len(s), bool), a.length, a.width, a.agent_class, j)
        for j, (s, a) in enumerate(zip(states, scene.agents, strict=True))
    ]
    data, frame = lib.build_scene(agents, road, model.config.dataset)
    with torch.no_grad():
        out = model(collate_batch([data]))
    return out.pi.double().numpy(), frame.to_world(out.mean.double().numpy())


def _check_against_library(
    client: Client, store: dict[str, Path], model_id: str, scene: SceneInput, states: np.ndarray, atol: float
) -> None:
    response = client.predict(scene, model=model_id, decimals=8)
    (result,) = response.scenes
    assert (result.model, result.id, len(result.agents)) == (model_id, scene.id, len(scene.agents))
    np.testing.assert_allclose(result.timestamps, 100.0 + DT * np.arange(1, 26), atol=1e-6)
    pi, means = library_prediction(store[model_id], scene, states)
    for i, agent in enumerate(result.agents):
        order = np.argsort(-pi[i], kind="stable")
        np.testing.assert_allclose(agent.weights(), pi[i, order], atol=atol)
        np.testing.assert_allclose(agent.means(), means[i, order], atol=atol)
        covs = agent.covariances()
        assert covs.shape == (3, 25, 2, 2) and np.all(np.linalg.eigvalsh(covs) > 0)


def test_health_and_models(client: Client, backend: str) -> None:
    assert client.health().status == "ok"
    ready = client.ready()
    assert ready.ready and ready.models == len(MODELS) and ready.skipped == 0
    listing = client.models()
    assert [m.id for m in listing.models] == sorted(MODELS)
    assert listing.defaults == {"highway": "highd/2xi-rk4", "roundabout": "round/ct-heun"}
    assert {m.backend for m in listing.models} == {backend}
    info = client.model("round/ct-heun")
    assert (info.motion, info.solver, info.dataset, info.components) == ("ct", "heun", "round", 3)
    assert info.history_steps == HISTORY_STEPS["round"] and info.parameters > 0 and len(info.sha256) == 64
    for unknown in ("round/ct-rk4", "../round-ct-heun.pt"):
        with pytest.raises(NotFoundError):
            client.model(unknown)


def test_highway_prediction_matches_the_library(client: Client, store: dict[str, Path], backend: str) -> None:
    _check_against_library(client, store, "highd/2xi-rk4", HIGHWAY, HIGHWAY_STATES, ATOL[backend])


def test_roundabout_prediction_matches_the_library(
    client: Client, store: dict[str, Path], backend: str
) -> None:
    _check_against_library(client, store, "round/ct-heun", ROUNDABOUT, ROUND_STATES, ATOL[backend])


def test_two_scenes_take_their_roads_default_models(client: Client) -> None:
    response = client.predict([HIGHWAY, ROUNDABOUT], agents=[0], components=1, covariances=False)
    assert [s.model for s in response.scenes] == ["highd/2xi-rk4", "round/ct-heun"]
    assert [[a.id for a in s.agents] for s in response.scenes] == [[0], [0]]
    agent = response.scenes[1].agents[0]
    assert agent.weights().tolist() == [1.0] and agent.means().shape == (1, 25, 2)
    assert agent.components[0].covariances is None


def test_y_down_frame_mirrors_the_prediction(client: Client) -> None:
    up = client.predict(ROUNDABOUT, decimals=8).scenes[0]
    wire = ROUNDABOUT.model_dump(mode="json", by_alias=True, exclude_none=True)
    wire["y_axis"] = "down"
    wire["road"]["centre"][1] *= -1
    for agent in wire["agents"]:
        for s in agent["history"]:
            s["y"], s["vy"], s["ay"], s["heading"] = -s["y"], -s["vy"], -s["ay"], -s["heading"]
    down = client.predict(wire, decimals=8).scenes[0]
    for a, b in zip(up.agents, down.agents, strict=True):
        np.testing.assert_allclose(b.means(), a.means() * [1.0, -1.0], atol=1e-5)


def test_bad_input_gets_the_offending_path(client: Client) -> None:
    wire = ROUNDABOUT.model_dump(mode="json", by_alias=True, exclude_none=True)
    wire["agents"][1]["id"] = wire["agents"][0]["id"]
    with pytest.raises(UnprocessableEntityError) as info:
        client.predict(wire)
    assert info.value.path == "scenes[0].agents[1].id" and info.value.code == "validation_error"
    with pytest.raises(NotFoundError):
        client.predict(ROUNDABOUT, model="round/none-rk4")
    with pytest.raises(RequestTooLargeError):
        client.predict([ROUNDABOUT] * 65)


def test_concurrent_async_requests_agree(server: str) -> None:
    async def run() -> list[np.ndarray]:
        async with AsyncClient(server, max_retries=2) as client:
            responses = await asyncio.gather(*(client.predict(ROUNDABOUT, decimals=8) for _ in range(8)))
        return [r.scenes[0].agents[2].means() for r in responses]

    means = asyncio.run(run())
    for m in means[1:]:
        np.testing.assert_allclose(m, means[0], atol=1e-5)
