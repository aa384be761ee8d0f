"""Client histories -> the 0.2 s grid: resampling, estimates, heading, mirroring, and refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mtpgo.scene import DT
from mtpgo.service.errors import InvalidInput
from mtpgo.service.history import _gradient, resample_histories, resample_history
from mtpgo.service.schemas import State


def _track(rate_hz: float, seconds: float, t0: float = 50.0, **given: bool) -> list[State]:
    """A car on a parabola p(t) = p0 + v t + a t^2 / 2 (exactly known v, a, heading)."""
    n = round(seconds * rate_hz) + 1
    out = []
    for i in range(n):
        tau = (i - n + 1) / rate_hz  # time relative to t0 (<= 0)
        x, y = 10.0 + 8.0 * tau + 0.5 * 1.0 * tau**2, -3.0 + 2.0 * tau + 0.5 * -0.4 * tau**2
        vx, vy = 8.0 + 1.0 * tau, 2.0 - 0.4 * tau
        s = State(t=t0 + tau, x=x, y=y)
        if given.get("v"):
            s = s.model_copy(update={"vx": vx, "vy": vy})
        if given.get("a"):
            s = s.model_copy(update={"ax": 1.0, "ay": -0.4})
        if given.get("heading"):
            s = s.model_copy(update={"heading": math.atan2(vy, vx)})
        out.append(s)
    return out


def _truth(steps: int) -> np.ndarray:
    tau = -DT * np.arange(steps - 1, -1, -1)
    vx, vy = 8.0 + tau, 2.0 - 0.4 * tau
    return np.stack(
        [
            10 + 8 * tau + 0.5 * tau**2,
            -3 + 2 * tau - 0.2 * tau**2,
            vx,
            vy,
            np.ones_like(tau),
            -0.4 * np.ones_like(tau),
            np.arctan2(vy, vx),
        ],
        axis=1,
    )


@pytest.mark.parametrize("rate_hz", [5.0, 10.0, 25.0])
def test_uniform_rates_resample_exactly(rate_hz: float) -> None:
    states, present = resample_history(_track(rate_hz, 4.0, v=True, a=True, heading=True), 50.0, 15)
    assert present.all()
    np.testing.assert_allclose(states, _truth(15), atol=1e-9)


@pytest.mark.parametrize("rate_hz", [5.0, 25.0])
def test_estimates_from_positions(rate_hz: float) -> None:
    """Central differences are exact on a parabola inside; one-sided second order at the ends too."""
    states, _ = resample_history(_track(rate_hz, 3.0), 50.0, 10)
    np.testing.assert_allclose(states, _truth(10), atol=1e-6)


def test_short_history_is_masked_at_the_start() -> None:
    states, present = resample_history(_track(25.0, 0.5), 50.0, 10)
    assert present.tolist() == [False] * 7 + [True] * 3  # 0.5 s covers t0, t0-0.2, t0-0.4
    assert not states[~present].any()


def test_rate_not_dividing_the_step_is_interpolated() -> None:
    states, present = resample_history(_track(30.0, 2.0, v=True, a=True, heading=True), 50.0, 10)
    assert present.all()
    np.testing.assert_allclose(states[:, :2], _truth(10)[:, :2], atol=2e-3)  # linear interpolation error


def test_y_down_frame_is_mirrored() -> None:
    up, _ = resample_history(_track(5.0, 2.0, v=True, a=True, heading=True), 50.0, 10)
    mirrored = [
        s.model_copy(update={k: -getattr(s, k) for k in ("y", "vy", "ay", "heading")})
        for s in _track(5.0, 2.0, v=True, a=True, heading=True)
    ]
    down, _ = resample_history(mirrored, 50.0, 10, y_sign=-1.0)
    np.testing.assert_allclose(down, up, atol=1e-12)


def test_heading_held_over_standstill_and_fallback() -> None:
    moving = [State(t=k * 0.2, x=min(k, 3) * 1.0, y=min(k, 3) * 1.0) for k in range(6)]  # stops at k = 3
    states, _ = resample_history(moving, 1.0, 6)
    np.testing.assert_allclose(states[:, 6], math.pi / 4, atol=1e-12)
    parked = [State(t=k * 0.2, x=5.0, y=1.0) for k in range(4)]
    states, _ = resample_history(parked, 0.6, 4, fallback_heading=math.pi)
    np.testing.assert_allclose(states[:, 6], math.pi)


def test_heading_interpolates_across_the_branch_cut() -> None:
    states = [
        State(t=0.0, x=0, y=0, vx=-1, vy=0.01, ax=0, ay=0, heading=math.pi - 0.1),
        State(t=0.1, x=0, y=0, vx=-1, vy=0, ax=0, ay=0, heading=-math.pi + 0.1),
    ]
    out, present = resample_history(states, 0.1, 2, loc=("h",))
    assert present.tolist() == [False, True] and out[1, 6] == pytest.approx(-math.pi + 0.1)
    states = [
        State(t=k * 0.1, x=0, y=0, vx=-1, vy=0, ax=0, ay=0, heading=h)
        for k, h in enumerate([3.0, -3.0, -2.9])
    ]
    out, _ = resample_history(states, 0.2, 2)
    assert out[0, 6] == pytest.approx(3.0)  # no excursion through 0


@pytest.mark.parametrize(
    ("times", "kind", "index"),
    [
        ([0.0, 0.2, 0.2, 0.4], "time_order", 2),
        ([0.0, 0.2, 0.6, 0.8], "time_gap", 2),
        ([0.0, 0.5, 1.0], "sampling_rate", 1),
        ([0.0, 0.04, 0.08, 0.12], "not_at_prediction_time", 3),
    ],
)
def test_bad_time_stamps(times: list[float], kind: str, index: int) -> None:
    states = [State(t=t, x=t, y=0.0) for t in times]
    with pytest.raises(InvalidInput) as err:
        t0 = 0.8 if kind == "not_at_prediction_time" else times[-1]
        resample_history(states, t0, 10, loc=("h",))
    (detail,) = err.value.errors
    assert detail.type == kind and detail.path == f"h[{index}].t"


def test_too_few_states_to_estimate() -> None:
    with pytest.raises(InvalidInput, match="velocities needs at least 2"):
        resample_history([State(t=0.0, x=0.0, y=0.0)], 0.0, 10)
    with pytest.raises(InvalidInput, match="accelerations needs at least 3"):
        resample_history([State(t=0.0, x=0.0, y=0.0), State(t=0.2, x=1.0, y=0.0)], 0.2, 10)
    one = [State(t=0.0, x=0.0, y=0.0, vx=1.0, vy=0.0, ax=0.0, ay=0.0)]
    states, present = resample_history(one, 0.0, 10)  # a single full state is enough
    assert present.sum() == 1 and states[-1, 2] == 1.0


@pytest.mark.parametrize("n", [2, 3, 4, 9])
def test_gradient_is_numpys_on_uneven_spacing(n: int) -> None:
    rng = np.random.default_rng(n)
    t = np.cumsum(rng.uniform(0.02, 0.2, n))
    values = rng.normal(size=(n, 2)) * 10
    expected = np.gradient(values, t, axis=0, edge_order=2 if n >= 3 else 1)
    np.testing.assert_allclose(_gradient(values, t), expected, rtol=1e-12, atol=1e-12)


def _random_agents(rng: np.random.Generator, agents: int, rate_hz: float, given: dict[str, bool]) -> list:
    """Agents observed at the same instants: random curves, some standing still, some turning."""
    n = round(rng.uniform(0.6, 3.5) * rate_hz) + 1
    tau = (np.arange(n) - n + 1) / rate_hz
    out = []
    for _ in range(agents):
        still = rng.random() < 0.2
        p0, v0, acc = rng.normal(0, 30, 2), rng.normal(0, 0 if still else 12, 2), rng.normal(0, 1.5, 2)
        turn = rng.normal(0, 0.4)
        states = []
        for s in tau:
            c, sn = math.cos(turn * s), math.sin(turn * s)
            v = np.array([c * v0[0] - sn * v0[1], sn * v0[0] + c * v0[1]]) + acc * s
            p = p0 + v0 * s + 0.5 * acc * s**2
            fields = {"vx": v[0], "vy": v[1], "ax": acc[0], "ay": acc[1], "heading": math.atan2(v[1], v[0])}
            picked = {k: float(fields[k]) for k in fields if given[k[:1] if k != "heading" else "h"]}
            states.append(State(t=50.0 + float(s), x=float(p[0]), y=float(p[1]), **picked))
        out.append(states)
    return out


@pytest.mark.parametrize("seed", range(12))
def test_a_scene_resampled_at_once_equals_each_agent_resampled(seed: int) -> None:
    rng = np.random.default_rng(seed)
    rate = [5.0, 10.0, 25.0, 30.0, 12.5][seed % 5]  # 30 and 12.5 Hz interpolate between samples
    given = {k: bool(rng.random() < 0.5) for k in ("v", "a", "h")}
    agents = _random_agents(rng, int(rng.integers(1, 12)), rate, given)
    y_sign = -1.0 if seed % 3 == 0 else 1.0
    shared = resample_histories(agents, 50.0, 16, y_sign=y_sign, fallback_heading=0.7)
    assert shared is not None
    for history, (states, present) in zip(agents, shared, strict=True):
        one, one_present = resample_history(history, 50.0, 16, y_sign=y_sign, fallback_heading=0.7)
        assert np.array_equal(states, one) and np.array_equal(present, one_present)  # to the bit


def test_scenes_outside_the_shared_case_go_agent_by_agent() -> None:
    rng = np.random.default_rng(0)
    both = {"v": True, "a": False, "h": False}
    a, b = _random_agents(rng, 2, 10.0, both)
    assert resample_histories([a, b[1:]], 50.0, 16) is None  # other lengths
    shifted = [s.model_copy(update={"t": s.t + 0.01}) for s in b]
    assert resample_histories([a, shifted], 50.0, 16) is None  # other instants (and not at t0)
    bare = [State(t=s.t, x=s.x, y=s.y) for s in b]
    assert resample_histories([a, bare], 50.0, 16) is None  # velocity given by one agent only
    jump = [*a[:-1], a[-1].model_copy(update={"x": a[-1].x + 500.0})]
    assert resample_histories([bare, [State(t=s.t, x=s.x, y=s.y) for s in jump]], 50.0, 16) is None
    with pytest.raises(InvalidInput, match="velocity vx="):  # the agent-by-agent path names it
        resample_history([State(t=s.t, x=s.x, y=s.y) for s in jump], 50.0, 16)
    assert resample_histories([a[:2], b[:2]], 50.0, 16) is None  # under 3 states
