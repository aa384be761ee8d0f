"""Property: no request body, however malformed, gets a 5xx (fake models; real ones in test_e2e)."""

from __future__ import annotations

import json
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mtpgo.scene import AGENT_CLASSES
from mtpgo.service.schemas import ErrorResponse, PredictResponse

NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e4, max_value=1e4),
    st.sampled_from([0.0, -0.0, 1e6, -1e6, 1e-300, 5e-324, 1e300]),
    st.integers(min_value=-(10**20), max_value=10**20),
)
SANE = st.floats(min_value=-500.0, max_value=500.0)
JSON = st.recursive(
    st.none() | st.booleans() | NUMBERS | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)


@st.composite
def histories(draw: st.DrawFn) -> list[dict[str, Any]]:
    """A plausible history: uniform time stamps at 0.2 s or finer, consistent optional fields."""
    n = draw(st.integers(min_value=1, max_value=12))
    dt = draw(st.sampled_from([0.04, 0.2, 0.1, 1 / 30, 0.2]))
    t0 = draw(st.floats(-1e4, 1e4))
    fields = draw(
        st.sampled_from([(), ("vx", "vy"), ("vx", "vy", "ax", "ay"), ("vx", "vy", "ax", "ay", "heading")])
    )
    x, y = draw(SANE), draw(SANE)
    vx, vy = draw(st.floats(-40, 40)), draw(st.floats(-40, 40))
    out = []
    for k in range(n):
        tau = (k - n + 1) * dt
        state: dict[str, Any] = {"t": t0 + tau, "x": x + vx * tau, "y": y + vy * tau}
        for name in fields:
            state[name] = draw(st.floats(-50, 50))
        out.append(state)
    return out


@st.composite
def scenes(draw: st.DrawFn) -> dict[str, Any]:
    n = draw(st.integers(min_value=1, max_value=5))
    agents = [
        {
            "id": draw(st.one_of(st.just(i), st.just(f"a{i}"))),
            "class": draw(st.sampled_from(AGENT_CLASSES)),
            "length": draw(st.floats(0.5, 20)),
            "width": draw(st.floats(0.5, 3)),
            "history": draw(histories()),
        }
        for i in range(n)
    ]
    t_end = max(a["history"][-1]["t"] for a in agents)
    for a in agents:  # every agent observed at t0 (mostly)
        shift = t_end - a["history"][-1]["t"]
        for state in a["history"]:
            state["t"] += shift
    if draw(st.booleans()):
        markings = sorted(
            draw(st.sets(st.floats(-50, 50).map(lambda v: round(v, 2)), min_size=2, max_size=5))
        )
        road: dict[str, Any] = {
            "type": "highway",
            "lane_markings": markings,
            "driving_direction": draw(st.sampled_from([1, 2])),
        }
    else:
        road = {"type": "roundabout", "centre": [draw(SANE), draw(SANE)]}
    scene: dict[str, Any] = {"road": road, "agents": agents}
    extra = draw(
        st.fixed_dictionaries(
            {},
            optional={
                "y_axis": st.sampled_from(["up", "down"]),
                "target": st.integers(0, 4),
                "id": st.text(max_size=8),
            },
        )
    )
    return scene | extra


def _perturb(draw: st.DrawFn, node: Any) -> Any:
    """Replace one randomly chosen leaf or subtree of ``node`` by a wild value."""
    if isinstance(node, dict) and node and draw(st.integers(0, 3)):
        key = draw(st.sampled_from(sorted(node, key=str)))
        return node | {key: _perturb(draw, node[key])}
    if isinstance(node, list) and node and draw(st.integers(0, 3)):
        i = draw(st.integers(0, len(node) - 1))
        return [*node[:i], _perturb(draw, node[i]), *node[i + 1 :]]
    return draw(st.one_of(NUMBERS, JSON))


@st.composite
def requests(draw: st.DrawFn) -> Any:
    body: Any = {"scenes": draw(st.lists(scenes(), min_size=1, max_size=3))}
    options = draw(
        st.fixed_dictionaries(
            {},
            optional={
                "components": st.integers(1, 10),
                "covariances": st.booleans(),
                "decimals": st.integers(0, 12),
                "agents": st.lists(st.integers(0, 4), max_size=3),
            },
        )
    )
    body["options"] = options
    if draw(st.booleans()):
        body["model"] = draw(st.sampled_from(["round/2xi-rk4", "highd/2xi-rk4", "../x", "highd/cv-rk4"]))
    for _ in range(draw(st.sampled_from([0, 0, 0, 1, 1, 2]))):
        body = _perturb(draw, body)
    return draw(
        st.sampled_from(
            [
                body,
                body,
                body,
                body["scenes"][0]
                if isinstance(body, dict) and body.get("scenes") and isinstance(body["scenes"], list)
                else body,
            ]
        )
    )


@settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(body=requests())
def test_no_request_gets_a_5xx(service: Any, body: Any) -> None:
    content = json.dumps(body, allow_nan=True).encode()
    r = service.request("POST", "/predict", content=content, headers={"content-type": "application/json"})
    assert r.status_code < 500, (r.status_code, r.text[:500], content[:500])
    if r.status_code == 200:
        PredictResponse.model_validate(r.json())
    else:
        ErrorResponse.model_validate(r.json())
