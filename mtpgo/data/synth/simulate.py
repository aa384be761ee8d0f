"""Run SUMO on a scenario and read its floating-car data (FCD).

One call of :func:`simulate` builds the network, draws the vehicle types, writes the route file, runs
``sumo`` at the recording frame rate and returns the FCD as a table. SUMO's FCD reference point is the
FRONT bumper centre and its angle is compass style (0 = north, clockwise, degrees); conversion to box
centres and mathematical headings happens in :mod:`mtpgo.data.synth.kinematics`.
"""

from __future__ import annotations

import logging
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from mtpgo.data.synth.demand import DrawnType, draw_types, routes_xml
from mtpgo.data.synth.network import build_network, highway_recorded_edges, sumo_binary
from mtpgo.data.synth.scenarios import HighwayScenario, Scenario

__all__ = ["FRAME_RATE", "SimulationResult", "simulate"]

logger = logging.getLogger(__name__)

FRAME_RATE: float = 25.0
# FCD columns (SUMO names) -> ours
_FCD_COLUMNS = {
    "timestep_time": "time",
    "vehicle_id": "vehicle",
    "vehicle_x": "x_front",
    "vehicle_y": "y_front",
    "vehicle_angle": "angle",
    "vehicle_type": "vtype",
    "vehicle_speed": "speed",
    "vehicle_acceleration": "accel",
}


@dataclass
class SimulationResult:
    """What one SUMO run produced.

    Attributes:
        fcd: one row per vehicle and frame: ``vehicle`` (str), ``vtype`` (str), ``frame`` (int, 0 at
            the end of the warm-up), ``x_front``, ``y_front`` [m], ``angle`` [deg, compass],
            ``speed`` [m/s], ``accel`` [m/s^2], sorted by vehicle then frame.
        types: the drawn vehicle types (sizes and classes by SUMO vType id).
        net_file: text of the compiled SUMO network (for drawing the background image).
        num_frames: number of recorded frames (``frame`` runs from 0 to ``num_frames - 1``).
    """

    fcd: pd.DataFrame
    types: list[DrawnType]
    net_file: str
    num_frames: int


def simulate(scn: Scenario, num_frames: int, seed: int, workdir: Path | None = None) -> SimulationResult:
    """Simulate ``num_frames`` frames at 25 Hz of ``scn`` after ``scn.warmup`` seconds of warm-up.

    Args:
        scn: the scenario.
        num_frames: frames to record (0 .. ``num_frames - 1``).
        seed: seed of SUMO and of the vehicle-size draws; the same seed gives the same result.
        workdir: where to keep SUMO's files; a temporary directory (removed afterwards) when None.

    Raises:
        ValueError: ``num_frames`` < 1.
        RuntimeError: SUMO failed (its error output is in the message).
    """
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    if workdir is None:
        with tempfile.TemporaryDirectory(prefix="mtpgo-sumo-") as tmp:
            return simulate(scn, num_frames, seed, Path(tmp))
    rng = np.random.default_rng(seed)
    types = draw_types(scn.vehicle_types, rng)
    dt = 1.0 / FRAME_RATE
    warmup_steps = round(scn.warmup * FRAME_RATE)
    end = (warmup_steps + num_frames) * dt
    net = build_network(scn, workdir)
    routes = workdir / "routes.rou.xml"
    routes.write_text(routes_xml(scn, types, end))
    fcd_file = workdir / "fcd.csv"
    cmd = [
        sumo_binary("sumo"),
        "--net-file", str(net),
        "--route-files", str(routes),
        "--step-length", f"{dt}",
        "--begin", "0",
        # the last step SUMO writes is `end - dt`
        "--end", f"{end + 0.5 * dt:.4f}",
        "--seed", str(int(seed) % 2**31),
        "--time-to-teleport", "-1",
        "--collision.action", "warn",
        "--fcd-output", str(fcd_file),
        "--fcd-output.attributes", "x,y,angle,type,speed,acceleration",
        "--device.fcd.begin", f"{warmup_steps * dt:.4f}",
        "--precision", "6",
        "--no-step-log", "true",
        "--no-warnings", "true",
        "--duration-log.disable", "true",
    ]  # fmt: skip
    if scn.lateral_resolution is not None:
        cmd += ["--lateral-resolution", f"{scn.lateral_resolution}"]
    if isinstance(scn, HighwayScenario):
        filt = workdir / "fcd_edges.txt"
        filt.write_text("\n".join(highway_recorded_edges(scn, net.read_text())) + "\n")
        cmd += ["--fcd-output.filter-edges.input-file", str(filt)]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"sumo failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
    fcd = _read_fcd(fcd_file, warmup_steps, num_frames)
    logger.debug("SUMO seed %d: %d FCD rows, %d vehicles", seed, len(fcd), fcd["vehicle"].nunique())
    return SimulationResult(fcd=fcd, types=types, net_file=net.read_text(), num_frames=num_frames)


def _read_fcd(path: Path, warmup_steps: int, num_frames: int) -> pd.DataFrame:
    raw = pd.read_csv(
        path, sep=";", usecols=list(_FCD_COLUMNS), dtype={"vehicle_id": str, "vehicle_type": str}
    )
    raw = raw.dropna(subset=["vehicle_id"]).rename(columns=_FCD_COLUMNS)
    frame = np.rint(raw["time"].to_numpy() * FRAME_RATE).astype(np.int64) - warmup_steps
    fcd = raw.drop(columns="time").assign(frame=frame)
    fcd = fcd[(fcd["frame"] >= 0) & (fcd["frame"] < num_frames)]
    return fcd.sort_values(["vehicle", "frame"], kind="stable").reset_index(drop=True)
