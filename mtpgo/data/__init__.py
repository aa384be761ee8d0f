"""highD/rounD readers, scene preprocessing, on-disk cache and datasets.

The SUMO generator lives in :mod:`mtpgo.data.synth`.

The scene-building path shared with the service is :func:`build_scene` with the road context types
:class:`HighwayRoad` and :class:`RoundaboutRoad`. The names below are imported lazily (on first use), so
that ``import mtpgo.data.<module>`` and the ``mtpgo data`` command line do not pay for torch and
torch_geometric until they need them.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mtpgo.data.errors import DataFormatError
    from mtpgo.data.features import (
        HighwayRoad,
        Road,
        RoundaboutRoad,
        lane_deviation,
        road_deviation,
        road_features,
        roundabout_features,
        wrap_angle,
    )
    from mtpgo.data.scenes import AgentHistory, SceneFrame, build_scene, class_index

_LAZY: dict[str, str] = {
    "DataFormatError": "mtpgo.data.errors",
    "HighwayRoad": "mtpgo.data.features",
    "Road": "mtpgo.data.features",
    "RoundaboutRoad": "mtpgo.data.features",
    "lane_deviation": "mtpgo.data.features",
    "road_deviation": "mtpgo.data.features",
    "road_features": "mtpgo.data.features",
    "roundabout_features": "mtpgo.data.features",
    "wrap_angle": "mtpgo.data.features",
    "AgentHistory": "mtpgo.data.scenes",
    "SceneFrame": "mtpgo.data.scenes",
    "build_scene": "mtpgo.data.scenes",
    "class_index": "mtpgo.data.scenes",
}

__all__ = [
    "AgentHistory",
    "DataFormatError",
    "HighwayRoad",
    "Road",
    "RoundaboutRoad",
    "SceneFrame",
    "build_scene",
    "class_index",
    "lane_deviation",
    "road_deviation",
    "road_features",
    "roundabout_features",
    "wrap_angle",
]


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'mtpgo.data' has no attribute {name!r}")
    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value
    return value
