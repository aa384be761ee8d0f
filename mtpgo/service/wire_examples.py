"""Worked examples of the wire format: the request and response shown in the OpenAPI docs.

The request is a two-agent roundabout scene (one agent with positions only, one with full states); the
response has the shape of a real answer to it with two components (values illustrative: docs/service.md
shows one captured from a running server).
"""

from __future__ import annotations

from typing import Any, Final

from mtpgo.scene import DT, HORIZON_STEPS

__all__ = ["EXAMPLE_HIGHWAY_SCENE", "EXAMPLE_REQUEST", "EXAMPLE_RESPONSE"]


def _example_history(x0: float, y0: float, vx: float, vy: float, n: int) -> list[dict[str, float]]:
    return [
        {
            "t": round(100.0 + DT * (k - n + 1), 3),
            "x": round(x0 + vx * DT * (k - n + 1), 3),
            "y": round(y0 + vy * DT * (k - n + 1), 3),
        }
        for k in range(n)
    ]


EXAMPLE_REQUEST: Final[dict[str, Any]] = {
    "scenes": [
        {
            "id": "roundabout-1",
            "road": {"type": "roundabout", "centre": [81.0, -47.0]},
            "agents": [
                {
                    "id": 7,
                    "class": "car",
                    "length": 4.6,
                    "width": 1.9,
                    "history": _example_history(60.0, -40.0, 6.0, -1.5, 6),
                },
                {
                    "id": 9,
                    "class": "truck",
                    "length": 9.5,
                    "width": 2.5,
                    "history": [
                        {
                            "t": 99.6,
                            "x": 95.0,
                            "y": -60.0,
                            "vx": -4.0,
                            "vy": 3.0,
                            "ax": 0.0,
                            "ay": 0.0,
                            "heading": 2.498,
                        },
                        {
                            "t": 99.8,
                            "x": 94.2,
                            "y": -59.4,
                            "vx": -4.0,
                            "vy": 3.0,
                            "ax": 0.0,
                            "ay": 0.0,
                            "heading": 2.498,
                        },
                        {
                            "t": 100.0,
                            "x": 93.4,
                            "y": -58.8,
                            "vx": -4.0,
                            "vy": 3.0,
                            "ax": 0.0,
                            "ay": 0.0,
                            "heading": 2.498,
                        },
                    ],
                },
            ],
        }
    ],
    "options": {"components": 2, "covariances": True},
}


def _example_agent(agent_id: int, x0: float, y0: float, vx: float, vy: float) -> dict[str, Any]:
    """A constant-velocity two-component mixture, shaped like a real answer (values illustrative)."""
    steps = range(1, HORIZON_STEPS + 1)
    components = []
    for weight, turn in ((0.71, 0.0), (0.29, 0.05)):
        means = [[round(x0 + vx * DT * k, 3), round(y0 + (vy + turn * k) * DT * k, 3)] for k in steps]
        covs = [[[round(0.01 * k * k, 4), 0.0], [0.0, round(0.004 * k * k, 4)]] for k in steps]
        components.append({"weight": weight, "means": means, "covariances": covs})
    return {"id": agent_id, "components": components}


_EXAMPLE_TIMING: Final[dict[str, Any]] = {
    "queue_ms": 1.9,
    "inference_ms": 11.4,
    "total_ms": 15.2,
    "batch_size": 2,
    "batch_scenes": 1,
}
EXAMPLE_RESPONSE: Final[dict[str, Any]] = {
    "scenes": [
        {
            "id": "roundabout-1",
            "model": "round/2xi-rk4",
            "backend": "onnx",
            "t0": 100.0,
            "timestamps": [round(100.0 + DT * k, 3) for k in range(1, HORIZON_STEPS + 1)],
            "agents": [_example_agent(7, 60.0, -40.0, 6.0, -1.5), _example_agent(9, 93.4, -58.8, -4.0, 3.0)],
            "timing": _EXAMPLE_TIMING,
        }
    ],
    "timing": _EXAMPLE_TIMING,
}

EXAMPLE_HIGHWAY_SCENE: Final[dict[str, Any]] = {
    "id": "highway-1",
    "road": {"type": "highway", "lane_markings": [21.0, 24.8, 28.6], "driving_direction": 2},
    "y_axis": "down",
    "agents": [
        {
            "id": 1,
            "class": "car",
            "length": 4.8,
            "width": 1.9,
            "history": _example_history(120.0, 22.9, 31.0, 0.0, 11),
        },
        {
            "id": 2,
            "class": "truck",
            "length": 16.0,
            "width": 2.5,
            "history": _example_history(95.0, 26.7, 24.0, -0.3, 11),
        },
    ],
}
"""A highway scene in highD's image frame (y down): a car passing a truck on the lower carriageway."""
