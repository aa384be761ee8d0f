"""The roundabout ``ring`` road context: features, the rotated scene frame, the ring estimate."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mtpgo.data.centre import DEFAULT_RING_RADIUS, RING_HALF_WIDTH, estimate_ring
from mtpgo.data.features import RoundaboutRoad, ring_features, road_features
from mtpgo.data.preprocess import PreprocessConfig
from mtpgo.data.scenes import AgentHistory, SceneFrame, build_scene
from mtpgo.scene import DATASET_CONTEXTS, DT, HISTORY_STEPS, HORIZON_STEPS, ROAD_CONTEXTS, default_context

RING = RoundaboutRoad((0.0, 0.0), 14.0, 19.0)  # centre line 16.5 m


def circling(
    centre: tuple[float, float], radius: float, speed: float, bearing0: float, tid: int
) -> AgentHistory:
    """An agent moving counter-clockwise on a circle, at ``bearing0`` from the centre at t0."""
    steps = HISTORY_STEPS["round"]
    rate = speed / radius

    def rows(t: np.ndarray) -> np.ndarray:
        b = bearing0 + rate * t
        out = np.zeros((len(t), 7))
        out[:, 0] = centre[0] + radius * np.cos(b)
        out[:, 1] = centre[1] + radius * np.sin(b)
        out[:, 2], out[:, 3] = -speed * np.sin(b), speed * np.cos(b)
        out[:, 4], out[:, 5] = -speed * rate * np.cos(b), -speed * rate * np.sin(b)
        out[:, 6] = np.arctan2(np.cos(b), -np.sin(b))
        return out

    past = np.arange(-steps + 1, 1) * DT
    future = np.arange(1, HORIZON_STEPS + 1) * DT
    return AgentHistory(rows(past), np.ones(steps, bool), 4.5, 1.8, "car", tid, future=rows(future))


def test_every_dataset_context_is_a_road_context() -> None:
    assert {c for cs in DATASET_CONTEXTS.values() for c in cs} == set(ROAD_CONTEXTS)
    assert default_context("round") == "centre" and default_context("round", "ring") == "ring"
    with pytest.raises(ValueError, match="does not fit 'highd'"):
        default_context("highd", "ring")
    assert PreprocessConfig(dataset="round", context="ring").as_dict()["context"] == "ring"


def test_ring_features_known_values() -> None:
    feats = ring_features(np.array([[16.5, 0.0], [0.0, -10.0], [30.0, 40.0]]), RING)
    np.testing.assert_allclose(feats, [[16.5, 0.0], [10.0, -6.5], [50.0, 33.5]])
    np.testing.assert_allclose(road_features(np.array([[3.0, 4.0]]), RING, "ring"), [[5.0, -11.5]])


def test_ring_context_needs_the_ring_and_checks_it() -> None:
    with pytest.raises(ValueError, match="inner_radius and outer_radius"):
        ring_features(np.zeros((1, 2)), RoundaboutRoad((0.0, 0.0)))
    with pytest.raises(ValueError, match="go together"):
        RoundaboutRoad((0.0, 0.0), 5.0, None)
    with pytest.raises(ValueError, match="inner < outer"):
        RoundaboutRoad((0.0, 0.0), 9.0, 9.0)
    with pytest.raises(ValueError, match="centre or ring"):
        road_features(np.zeros((1, 2)), RING, "lanes")


def test_ring_frame_travel_along_x_and_centre_towards_y() -> None:
    agents = [circling((0.0, 0.0), 16.5, 6.0, 2.0, 1), circling((0.0, 0.0), 16.5, 6.0, 2.6, 2)]
    data, frame = build_scene(agents, RING, "round", context="ring")
    x = data.x[0, -1].double()
    np.testing.assert_allclose(x[:2], [0.0, 0.0], atol=1e-6)  # target at the origin
    np.testing.assert_allclose(x[2:4], [6.0, 0.0], atol=1e-5)  # CCW travel is +x
    np.testing.assert_allclose(x[4:6], [0.0, 6.0**2 / 16.5], atol=1e-5)  # centripetal: towards +y
    np.testing.assert_allclose(x[6], 0.0, atol=1e-6)
    np.testing.assert_allclose(x[7:], [16.5, 0.0], atol=1e-5)
    centre_in_scene = frame.to_scene(np.array([0.0, 0.0]))
    np.testing.assert_allclose(centre_in_scene, [0.0, 16.5], atol=1e-9)
    assert data.x[1, -1, 0] > 0  # the agent further counter-clockwise is ahead


@pytest.mark.parametrize("angle", [0.3, -2.0, 3.0])
def test_ring_scene_does_not_depend_on_the_sites_orientation_or_place(angle: float) -> None:
    """Rotating and moving the whole site (traffic and centre) leaves the scene unchanged."""
    agents = [circling((0.0, 0.0), 16.5, 6.0, b, i) for i, b in enumerate((2.0, 2.6, 1.1))]
    base, _ = build_scene(agents, RING, "round", context="ring")
    shift = np.array([120.0, -40.0])
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])

    def move(rows: np.ndarray) -> np.ndarray:
        out = rows.copy()
        for sl in (slice(0, 2), slice(2, 4), slice(4, 6)):
            out[:, sl] = rows[:, sl] @ rot.T
        out[:, 0:2] += shift
        out[:, 6] = np.angle(np.exp(1j * (rows[:, 6] + angle)))
        return out

    moved = [
        AgentHistory(move(a.states), a.present, a.length, a.width, a.agent_class, a.track_id, move(a.future))  # type: ignore[arg-type]
        for a in agents
    ]
    road = RoundaboutRoad(tuple(shift), RING.inner_radius, RING.outer_radius)
    other, frame = build_scene(moved, road, "round", context="ring")
    torch.testing.assert_close(other.x, base.x, atol=2e-4, rtol=0)
    torch.testing.assert_close(other.y, base.y, atol=2e-4, rtol=0)
    # and back: scene predictions map to the moved world
    world = frame.to_world(base.y[0, :, :2].double().numpy())
    np.testing.assert_allclose(world, moved[0].future[:, :2], atol=1e-3)  # type: ignore[index]


def test_rotated_frame_maps_covariances_like_samples() -> None:
    frame = SceneFrame((3.0, -1.0), False, 0.9)
    cov = np.array([[4.0, 1.2], [1.2, 1.0]])
    rng = np.random.default_rng(0)
    samples = rng.multivariate_normal([0.0, 0.0], cov, size=200_000)
    world = frame.to_world(samples)
    np.testing.assert_allclose(np.cov(world.T), frame.cov_to_world(cov), atol=0.05)
    torch.testing.assert_close(
        frame.cov_to_world(torch.tensor(cov)), torch.tensor(frame.cov_to_world(cov)), atol=1e-12, rtol=0
    )
    psi = np.array([0.0, 3.0])
    np.testing.assert_allclose(frame.angle_to_world(psi), np.angle(np.exp(1j * (psi + 0.9))))


def test_estimate_ring_from_circling_motion() -> None:
    agents = [circling((5.0, 5.0), 12.0, 5.0, b, i) for i, b in enumerate((0.0, 1.0, 2.0))]
    states = np.concatenate([a.states for a in agents])
    inner, outer, found = estimate_ring(states[:, :2], states[:, 2:4], (5.0, 5.0))
    assert found
    assert 0.5 * (inner + outer) == pytest.approx(12.0, abs=1e-6)
    assert outer - inner == pytest.approx(2 * RING_HALF_WIDTH)
    # clockwise or radial motion is not on the ring: the documented default is taken
    inner, outer, found = estimate_ring(states[:, :2], -states[:, 2:4], (5.0, 5.0))
    assert not found and 0.5 * (inner + outer) == pytest.approx(DEFAULT_RING_RADIUS)
