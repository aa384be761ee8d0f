"""highD/rounD readers, scene preprocessing, on-disk cache and datasets (and the SUMO generator in
:mod:`mtpgo.data.synth`).

The scene-building path shared with the service is :func:`build_scene` with the road context types
:class:`HighwayRoad` and :class:`RoundaboutRoad`.
"""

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
