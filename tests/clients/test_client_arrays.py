"""The numpy helpers of the client, and its dependency promise (httpx + pydantic; numpy only lazily)."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mtpgo_client import HighwayRoad, PredictResponse, RoundaboutRoad, SceneInput, scene_from_arrays

from mtpgo.service import schemas as server
from mtpgo.service.wire_examples import EXAMPLE_RESPONSE

SDK_ROOT = Path(__file__).resolve().parents[2] / "clients" / "python"
ROUND = RoundaboutRoad(type="roundabout", centre=(81.0, -47.0))


def _arrays(scene: SceneInput, field_names: tuple[str, ...]) -> np.ndarray:
    """(N, T, len(fields)) back from a scene on the full grid, NaN where a state or a field is absent."""
    steps = max(len(a.history) for a in scene.agents)
    out = np.full((len(scene.agents), steps, len(field_names)), np.nan)
    for i, agent in enumerate(scene.agents):
        for k, state in enumerate(agent.history):
            row = [getattr(state, f) for f in field_names]
            out[i, steps - len(agent.history) + k] = [np.nan if v is None else v for v in row]
    return out


def test_scene_from_arrays_round_trips() -> None:
    rng = np.random.default_rng(0)
    t = 10.0 + 0.2 * np.arange(8)
    pos = rng.normal(50.0, 10.0, size=(3, 8, 2))
    vel = rng.normal(0.0, 5.0, size=(3, 8, 2))
    heading = rng.uniform(-3.0, 3.0, size=(3, 8))
    pos[2, :3] = np.nan  # agent 2 entered late
    vel[1, 4, 0] = np.nan  # one velocity unknown: estimated by the service
    scene = scene_from_arrays(
        t,
        pos,
        road=ROUND,
        lengths=[4.5, 12.0, 0.8],
        widths=1.8,
        ids=["a", 2, "c"],
        classes=["car", "truck", "bicycle"],
        velocities=vel,
        headings=heading,
        scene_id="s1",
        target=2,
    )
    assert [a.id for a in scene.agents] == ["a", 2, "c"]
    assert [a.agent_class for a in scene.agents] == ["car", "truck", "bicycle"]
    assert [a.length for a in scene.agents] == [4.5, 12.0, 0.8] and {a.width for a in scene.agents} == {1.8}
    assert [len(a.history) for a in scene.agents] == [8, 8, 5]
    assert scene.agents[1].history[4].vx is None and scene.agents[1].history[4].vy is not None
    np.testing.assert_array_equal(_arrays(scene, ("x", "y")), pos)
    back_vel = _arrays(scene, ("vx", "vy"))
    np.testing.assert_array_equal(back_vel[:2], vel[:2])
    np.testing.assert_array_equal(_arrays(scene, ("heading",))[..., 0][:2], heading[:2])
    np.testing.assert_array_equal(_arrays(scene, ("t",))[0, :, 0], t)
    assert scene.agents[0].history[0].ax is None  # no accelerations given
    # what the client sends is what the service accepts
    wire = scene.model_dump(mode="json", by_alias=True, exclude_none=True)
    assert server.SceneInput.model_validate(wire).target == 2


def test_scene_from_arrays_takes_a_road_dict_and_scalars() -> None:
    scene = scene_from_arrays(
        [0.0, 0.2],
        [[[0.0, 1.0], [1.0, 1.0]]],
        road={"type": "highway", "lane_markings": [0.0, 3.5, 7.0], "driving_direction": 2},
        lengths=4.0,
        widths=2.0,
        y_axis="down",
    )
    assert isinstance(scene.road, HighwayRoad) and scene.y_axis == "down" and scene.agents[0].id == 0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"positions": np.zeros((2, 5, 3))}, r"positions \(N, T, 2\)"),
        ({"t": np.zeros((2, 5))}, r"need t \(T,\)"),
        ({"velocities": np.zeros((2, 4, 2))}, r"velocities must have shape \(2, 5, 2\)"),
        ({"headings": np.zeros((2, 5, 1))}, r"headings must have shape \(2, 5\)"),
        ({"lengths": [4.0, 4.0, 4.0]}, "lengths has 3 entries for 2 agents"),
        ({"ids": [1]}, "ids has 1 entries for 2 agents"),
        ({"positions": np.full((2, 5, 2), np.nan)}, r"agent 0 \(row 0\) has no finite position"),
    ],
)
def test_scene_from_arrays_rejects_bad_shapes(kwargs: dict[str, Any], message: str) -> None:
    args: dict[str, Any] = {"t": 0.2 * np.arange(5), "positions": np.zeros((2, 5, 2)), "lengths": 4.0}
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        scene_from_arrays(args.pop("t"), args.pop("positions"), road=ROUND, widths=2.0, **args)


def test_response_arrays_match_the_json() -> None:
    response = PredictResponse.model_validate(EXAMPLE_RESPONSE)
    scene = response.scenes[0]
    agent = scene.agent(9)
    raw = EXAMPLE_RESPONSE["scenes"][0]["agents"][1]["components"]
    assert agent.weights().shape == (2,) and agent.weights().tolist() == [c["weight"] for c in raw]
    assert agent.means().shape == (2, 25, 2) and agent.means()[1, 24].tolist() == raw[1]["means"][24]
    assert agent.covariances().shape == (2, 25, 2, 2)
    np.testing.assert_array_equal(agent.covariances()[0], np.asarray(raw[0]["covariances"]))
    with pytest.raises(KeyError, match=r"no agent 8 in scene 'roundabout-1'; returned: \[7, 9\]"):
        scene.agent(8)


def test_covariances_absent_raises() -> None:
    body = EXAMPLE_RESPONSE | {"scenes": [dict(EXAMPLE_RESPONSE["scenes"][0])]}
    body["scenes"][0]["agents"] = [
        {"id": 1, "components": [{"weight": 1.0, "means": [[0.0, 0.0]] * 25, "covariances": None}]}
    ]
    agent = PredictResponse.model_validate(body).scenes[0].agents[0]
    assert agent.means().shape == (1, 25, 2)
    with pytest.raises(ValueError, match="carries no covariances"):
        agent.covariances()


def test_client_imports_without_numpy_torch_or_mtpgo() -> None:
    """numpy is imported only by the array helpers; without it they say which extra to install."""
    code = (
        "import sys; sys.modules['numpy'] = None\n"
        "import mtpgo_client\n"
        "bad = sorted(m for m in ('torch', 'mtpgo', 'fastapi') if m in sys.modules)\n"
        "assert not bad, bad\n"
        "agent = mtpgo_client.AgentPrediction(id=1, components=[])\n"
        "try:\n    agent.means()\nexcept ImportError as e:\n    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "pip install 'mtpgo-client[numpy]'" in out


def test_distribution_depends_on_httpx_and_pydantic_only() -> None:
    project = tomllib.loads((SDK_ROOT / "pyproject.toml").read_text())["project"]
    assert project["name"] == "mtpgo-client"
    assert sorted(d.split(">")[0].split("=")[0] for d in project["dependencies"]) == ["httpx", "pydantic"]
    assert [d.split(">")[0] for d in project["optional-dependencies"]["numpy"]] == ["numpy"]
    assert (SDK_ROOT / "src" / "mtpgo_client" / "py.typed").exists()
