"""Synthetic highD/rounD recordings from Eclipse SUMO (``mtpgo data synth``)."""

from mtpgo.data.synth.generate import RecordingSummary, recording_seeds, synthesize
from mtpgo.data.synth.scenarios import (
    SCENARIOS,
    HighwayScenario,
    RoundaboutScenario,
    Scenario,
    VehicleType,
    get_scenario,
)

__all__ = [
    "SCENARIOS",
    "HighwayScenario",
    "RecordingSummary",
    "RoundaboutScenario",
    "Scenario",
    "VehicleType",
    "get_scenario",
    "recording_seeds",
    "synthesize",
]
