"""Predict three vehicles in a roundabout with a running mtpgo service.

Start the service (``make serve``, or ``docker run -p 8000:8000 mtpgo``), then::

    python clients/python/examples/predict_roundabout.py [--base-url http://127.0.0.1:8000] [--model ID]

Three vehicles are observed for 3 s at 25 Hz (the service resamples to 0.2 s): two circling the ring
counter-clockwise and one approaching it. The script prints, per vehicle, the most likely component's
predicted position every second with its 1-sigma extent, and the weights of the mixture.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
from mtpgo_client import Client, RoundaboutRoad, scene_from_arrays

CENTRE = (81.0, -47.0)  # roundabout centre [m] in the recording's frame (x east, y north)
RATE_HZ = 25.0
HISTORY_S = 3.0


def circling(radius: float, angle0: float, speed: float, t: np.ndarray) -> np.ndarray:
    """(T, 2) positions of a vehicle driving counter-clockwise on a circle about the centre."""
    angle = angle0 + speed / radius * (t - t[0])
    return np.stack([CENTRE[0] + radius * np.cos(angle), CENTRE[1] + radius * np.sin(angle)], axis=-1)


def approaching(start: tuple[float, float], speed: float, t: np.ndarray) -> np.ndarray:
    """(T, 2) positions of a vehicle heading straight for the centre, slowing down."""
    direction = np.subtract(CENTRE, start) / math.dist(CENTRE, start)
    s = speed * (t - t[0]) - 0.4 * (t - t[0]) ** 2
    return np.asarray(start) + s[:, None] * direction


def main() -> None:
    """Ask the service for a prediction of a roundabout scene and print it."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base-url", default=None, help="service URL (default: $MTPGO_BASE_URL or :8000)")
    parser.add_argument("--model", default=None, help="model id (default: the service's roundabout default)")
    args = parser.parse_args()

    t = 1000.0 + np.arange(int(HISTORY_S * RATE_HZ) + 1) / RATE_HZ  # client's own clock [s]
    positions = np.stack(
        [
            circling(20.0, -0.5 * math.pi, 7.0, t),
            circling(24.0, 0.3 * math.pi, 8.0, t),
            approaching((81.0 - 70.0, -47.0 + 6.0), 9.0, t),
        ]
    )  # (3, T, 2)
    scene = scene_from_arrays(
        t,
        positions,
        road=RoundaboutRoad(type="roundabout", centre=CENTRE),
        ids=["car-1", "van-2", "car-3"],
        classes=["car", "van", "car"],
        lengths=[4.6, 5.4, 4.4],
        widths=[1.9, 2.1, 1.8],
        scene_id="roundabout-demo",
    )

    with Client(args.base_url) as client:
        client.wait_until_ready(timeout=120)
        listing = client.models()
        print("models:", ", ".join(f"{m.id} ({m.backend})" for m in listing.models))
        response = client.predict(scene, model=args.model, components=3)
        result = response.scenes[0]
        timing = response.timing
        print(
            f"model {result.model} on {result.backend}: {timing.total_ms:.1f} ms total, "
            f"{timing.inference_ms:.1f} ms inference, batch of {timing.batch_size} agents"
        )
        for agent in result.agents:
            weights, means, covs = (
                agent.weights(),
                agent.means(),
                agent.covariances(),
            )  # (M,) (M,25,2) (M,25,2,2)
            print(f"\n{agent.id}: weights {np.round(weights, 3).tolist()}")
            for step in (4, 9, 14, 19, 24):  # 1 s, 2 s, ... 5 s ahead
                x, y = means[0, step]
                sx, sy = np.sqrt(np.diag(covs[0, step]))
                ahead = result.timestamps[step] - result.t0
                print(f"  t0+{ahead:.1f} s: ({x:7.2f}, {y:7.2f}) m  +-({sx:.2f}, {sy:.2f})")


if __name__ == "__main__":
    main()
