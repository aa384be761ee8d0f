"""Types of the shared SUMO runs of the generator tests (fixtures in ``conftest.py``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from mtpgo.data.synth.highd_writer import HighdRecording
from mtpgo.data.synth.round_writer import RoundRecording
from mtpgo.data.synth.scenarios import HighwayScenario, RoundaboutScenario
from mtpgo.data.synth.simulate import SimulationResult


@dataclass
class HighwayRun:
    """One highway recording: the SUMO result, the world-frame trajectories, the tables and the files."""

    scn: HighwayScenario
    sim: SimulationResult
    traj: pd.DataFrame
    rec: HighdRecording
    root: Path


@dataclass
class RoundaboutRun:
    """One roundabout recording, as :class:`HighwayRun`."""

    scn: RoundaboutScenario
    sim: SimulationResult
    traj: pd.DataFrame
    rec: RoundRecording
    root: Path
