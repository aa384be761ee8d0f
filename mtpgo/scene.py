"""The scene contract shared by the data pipeline, the model, training and the service.

A *scene* is one forecast objective: a target vehicle plus up to 10 neighbours, observed over a history
window and (in data sets) followed over a 5 s horizon. Every piece of the project speaks this layout.

One scene is a :class:`torch_geometric.data.Data` whose node-level attributes (first dimension ``n``,
the number of agents in the scene) are:

==============  ==================  ==========================================================
attribute       shape / dtype       meaning
==============  ==================  ==========================================================
``x``           (n, T, 9) float32   history features, SI units, in :data:`FEATURES` order
``hist_mask``   (n, T) bool         agent observed at that history step
``y``           (n, H, 7) float32   future kinematics, in :data:`KINEMATICS` order (zeros where
                                    ``fut_mask`` is False)
``fut_mask``    (n, H) bool         agent observed at that future step
``is_target``   (n,) bool           exactly one True per scene: the target vehicle
``length``      (n,) float32        vehicle length [m]
``width``       (n,) float32        vehicle width [m]
``agent_class`` (n,) int64          index into :data:`AGENT_CLASSES`
``track_id``    (n,) int64          track id in the recording (or the client's agent index)
==============  ==================  ==========================================================

Graph-level attributes (first dimension 1, concatenated to ``B`` by PyG batching):
``origin`` (1, 2) float64 world position of the target at prediction time, ``flip`` (1,) bool (highway
frame mirrored so travel is along +x), ``recording_id`` (1,) int64, ``frame`` (1,) int64 (frame of the
prediction time in the original 25 Hz recording).

Conventions:
- ``T`` history steps at ``DT`` spacing, the last one (index ``T - 1``) is the prediction time t0;
  ``T = HISTORY_STEPS[dataset]`` (highD 10 = 2 s, rounD 15 = 3 s; the data set's
  :class:`DatasetSpec` in :mod:`mtpgo.datasets`). Future step ``k`` (0-based) is
  t0 + (k + 1) * DT, ``H = HORIZON_STEPS`` = 25 (5 s).
- Every agent of a scene is present at t0 (``hist_mask[:, -1]`` is all True); earlier steps may be
  absent (masked, features zero there).
- Positions are relative to the target's position at t0, in a y-up frame. The highD reader first
  turns the image frame (y down) into a y-up world frame (y -> -y); on highways the scene frame is
  then rotated by 180 degrees for driving direction 1 (``flip`` True: x -> -x and y -> -y in the
  y-up world frame), so that the target travels along +x with the left of travel at +y. On
  roundabouts the frame is only translated (y up, x east).
- ``psi`` is the yaw angle in radians, counter-clockwise from +x of the scene frame, wrapped to
  (-pi, pi]. ``theta`` likewise, about the roundabout centre.
- Many scenes batch into one graph by :func:`mtpgo.collate.collate_batch` (a PyG ``Batch``): node
  tensors concatenated, ``batch`` (N,) the scene index per node, ``ptr`` and ``num_graphs``.
"""

from __future__ import annotations

from typing import Final

from mtpgo.datasets import DATASET_SPECS, DatasetSpec, LiveMapping, LiveNames, dataset_spec, per_dataset

__all__ = [
    "AGENT_CLASSES",
    "DATASETS",
    "DATASET_CONTEXTS",
    "DATASET_SPECS",
    "DOWNSAMPLE",
    "DT",
    "FEATURES",
    "FEATURE_DIM",
    "HISTORY_STEPS",
    "HORIZON_STEPS",
    "KINEMATICS",
    "MAX_NEIGHBOURS",
    "RAW_FRAME_RATE",
    "ROAD_CONTEXTS",
    "ROAD_FEATURES",
    "Dataset",
    "DatasetSpec",
    "dataset_spec",
    "default_context",
]

Dataset = str  # a key of DATASET_SPECS (mtpgo.datasets)
# the per-data-set tables below are live views of the registry, mtpgo.datasets.DATASET_SPECS
DATASETS: Final[LiveNames] = LiveNames()

RAW_FRAME_RATE: Final[float] = 25.0
DOWNSAMPLE: Final[int] = 5
DT: Final[float] = DOWNSAMPLE / RAW_FRAME_RATE  # 0.2 s
HORIZON_STEPS: Final[int] = 25  # 5 s
HISTORY_STEPS: Final[LiveMapping[str, int]] = per_dataset(lambda d: d.history_steps)  # 2 s, 3 s
MAX_NEIGHBOURS: Final[int] = 10

KINEMATICS: Final[tuple[str, ...]] = ("x", "y", "vx", "vy", "ax", "ay", "psi")
# Road contexts: the two road features of a scene and the scene frame they go with.
# - lanes: lateral deviation from lane centre / road centre in [-1, 1] (paper Table I, highD);
# - centre: distance [m] and angle [rad] about the roundabout centre, frame only translated (paper,
#   rounD); theta is a compass bearing, so it means something else at every site;
# - ring: distance [m] to the centre and signed offset [m] from the ring's centre line (+ outside),
#   in a frame rotated so that counter-clockwise travel at the target's bearing is +x and the centre
#   lies towards +y: nothing in it depends on the site's orientation or size.
ROAD_CONTEXTS: Final[dict[str, tuple[str, str]]] = {
    "lanes": ("d_y", "d_r"),
    "centre": ("r", "theta"),
    "ring": ("r", "d_ring"),
}
# contexts each data set can be prepared with; the first is the paper's (and old checkpoints')
DATASET_CONTEXTS: Final[LiveMapping[str, tuple[str, ...]]] = per_dataset(lambda d: d.contexts)
ROAD_FEATURES: Final[LiveMapping[str, tuple[str, str]]] = per_dataset(lambda d: ROAD_CONTEXTS[d.contexts[0]])
FEATURES: Final[LiveMapping[str, tuple[str, ...]]] = per_dataset(
    lambda d: KINEMATICS + ROAD_CONTEXTS[d.contexts[0]]
)


def default_context(dataset: str, context: str | None = None) -> str:
    """``context`` checked against ``dataset``; ``None`` gives the data set's paper context."""
    allowed = dataset_spec(dataset).contexts
    if context is None:
        return allowed[0]
    if context not in allowed:
        raise ValueError(f"road context {context!r} does not fit {dataset!r}; valid: {', '.join(allowed)}")
    return context


FEATURE_DIM: Final[int] = len(KINEMATICS) + 2  # 9

AGENT_CLASSES: Final[tuple[str, ...]] = (
    "car",
    "van",
    "truck",
    "bus",
    "trailer",
    "motorcycle",
    "bicycle",
    "pedestrian",
)
