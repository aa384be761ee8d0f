"""Generate synthetic highD/rounD recordings: seeds, parallel SUMO runs, files on disk.

Layout of an output directory ``OUT`` (the same as an unzipped highD/rounD download)::

    OUT/synth.json                 what was generated: the SUMO version, scenario parameters, seeds,
                                   durations (with ``--sites``: per recording its drawn site, geometry
                                   and parameters)
    OUT/data/NN_tracks.csv         one recording per NN, in the dataset's format
    OUT/data/NN_tracksMeta.csv
    OUT/data/NN_recordingMeta.csv
    OUT/data/NN_highway.png        (highway) or NN_background.png (roundabout)
    OUT/data/locations.json        (roundabout) {"<locationId>": {"centre": [x, y], ...}}: the centre in
                                   the recordings' frame, read by :mod:`mtpgo.data.readers`
"""

from __future__ import annotations

import dataclasses
import json
import logging
import multiprocessing
import os
import time
from collections.abc import Collection
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mtpgo.data.readers import LOCATIONS_FILE
from mtpgo.data.synth.highd_writer import highd_recording, highway_geometry, write_highd
from mtpgo.data.synth.images import HIGHD_METERS_PER_PIXEL, highway_image, roundabout_image
from mtpgo.data.synth.kinematics import to_trajectories
from mtpgo.data.synth.network import sumo_version
from mtpgo.data.synth.ramps import ROADS
from mtpgo.data.synth.round_writer import round_recording, write_round
from mtpgo.data.synth.scenarios import HighwayScenario, OffRamp, OnRamp, RoundaboutScenario, Scenario
from mtpgo.data.synth.simulate import FRAME_RATE, simulate
from mtpgo.data.synth.sites import SITE_FAMILIES, draw_site, site_rngs

__all__ = [
    "FIRST_RECORDING_ID",
    "RecordingJob",
    "RecordingSummary",
    "generate_recording",
    "recording_seeds",
    "site_info",
    "synthesize",
    "synthesize_sites",
]

logger = logging.getLogger(__name__)

# the datasets' first recording id: highD counts from 1, rounD from 0
FIRST_RECORDING_ID: dict[str, int] = {"highway": 1, "roundabout": 0}


@dataclass(frozen=True)
class RecordingJob:
    """One recording to generate (picklable: it crosses process boundaries)."""

    scenario: Scenario
    recording_id: int
    seed: int
    num_frames: int
    data_dir: Path


@dataclass(frozen=True)
class RecordingSummary:
    """What one generated recording holds."""

    recording_id: int
    seed: int
    num_frames: int
    num_tracks: int
    files: tuple[str, ...]
    seconds: float


def recording_seeds(seed: int, count: int) -> list[int]:
    """``count`` independent 31-bit seeds derived from ``seed`` (stable across runs and platforms)."""
    states = np.random.SeedSequence(seed).spawn(count)
    return [int(s.generate_state(1)[0] % 2**31) for s in states]


def _asdict(ramp: OnRamp | OffRamp | None) -> dict[str, Any] | None:
    return None if ramp is None else dataclasses.asdict(ramp)


def site_info(scn: Scenario) -> dict[str, Any]:
    """Geometry of the recorded site in the recordings' own frame (written to ``synth.json``)."""
    if isinstance(scn, HighwayScenario):
        geo = highway_geometry(scn)
        return {
            "imageMetersPerPixel": HIGHD_METERS_PER_PIXEL,
            "roadLength": geo.length,
            "lanesPerDirection": scn.lanes,
            "laneWidth": scn.lane_width,
            # a lane drop (merge bottleneck) just downstream of the image: the lead-out's lanes
            "leadOutLanes": scn.lanes if scn.lead_out_lanes is None else scn.lead_out_lanes,
            "speedLimit": -1.0 if scn.speed_limit is None else scn.speed_limit,
            "upperLaneMarkings": list(geo.upper_markings),
            "lowerLaneMarkings": list(geo.lower_markings),
            # per road: its ramps (None: none) and the image-x spans of its auxiliary lane(s), which
            # the markings list as one more lane outside the slow lane
            "ramps": {
                road: {
                    "onRamp": _asdict(scn.on_ramps[k]),
                    "offRamp": _asdict(scn.off_ramps[k]),
                    "auxLanes": [list(span) for span in geo.aux_spans[k]],
                }
                for k, road in enumerate(ROADS)
            },
        }
    h = scn.half_extent
    return {
        # in the recordings' local frame (that of xCenter, yCenter): the image's upper-left corner is 0, 0
        "centre": [h, -h],
        "imageMetersPerPixel": scn.ortho_px_to_meter * scn.image_scale,
        "ringRadius": scn.ring_radius,
        "innerRadius": scn.diameter / 2.0 - scn.ring_lane_width,
        "outerRadius": scn.diameter / 2.0,
        "armAngles": sorted(a % 360.0 for a in scn.arm_angles),
        # where each arm's exit leaves and its entry joins the ring centre line [deg, CCW from east]
        "exitAngles": sorted((a - scn.arm_spread) % 360.0 for a in scn.arm_angles),
        "entryAngles": sorted((a + scn.arm_spread) % 360.0 for a in scn.arm_angles),
        "armLaneWidth": scn.lane_width,
        "splitterIsland": scn.splitter_island,
        "flare": scn.flare,
        "entryAngle": scn.entry_angle,
    }


def generate_recording(job: RecordingJob) -> RecordingSummary:
    """Simulate and write one recording; the same job always writes the same bytes."""
    t0 = time.perf_counter()
    scn = job.scenario
    # rounD frames run 0..N (duration N / 25 s), highD frames 1..N: simulate N + 1 frames
    sim = simulate(scn, job.num_frames + 1, job.seed)
    traj = to_trajectories(sim.fcd, sim.types, 1.0 / FRAME_RATE)
    labels = {d.sumo_id: d.cls.label for d in sim.types}
    rng = np.random.default_rng(job.seed)
    rid, out = job.recording_id, job.data_dir
    if isinstance(scn, HighwayScenario):
        hd = highd_recording(traj, labels, scn, rid, job.num_frames, rng)
        paths = write_highd(hd, out, rid)
        image, suffix, n_tracks = highway_image(highway_geometry(scn)), "highway", len(hd.tracks_meta)
    else:
        rd = round_recording(traj, labels, scn, rid, job.num_frames + 1, rng)
        paths = write_round(rd, out, rid)
        image, suffix, n_tracks = roundabout_image(sim.net_file, scn), "background", len(rd.tracks_meta)
    paths.append(out / f"{rid:02d}_{suffix}.png")
    image.save(paths[-1], format="PNG")
    seconds = time.perf_counter() - t0
    logger.info("recording %02d: %d tracks, %d frames, %.1f s", rid, n_tracks, job.num_frames, seconds)
    return RecordingSummary(rid, job.seed, job.num_frames, n_tracks, tuple(p.name for p in paths), seconds)


def _frames_each(minutes: float, recordings: int) -> int:
    if minutes <= 0 or recordings < 1:
        raise ValueError(
            f"minutes must be > 0 and recordings >= 1, got minutes={minutes}, recordings={recordings}"
        )
    num_frames = round(minutes * 60.0 * FRAME_RATE / recordings)
    if num_frames < 2:
        raise ValueError(
            f"{minutes} min over {recordings} recordings leaves {num_frames} frames each; need >= 2"
        )
    return num_frames


def _run(jobs: list[RecordingJob], workers: int | None) -> list[RecordingSummary]:
    """Generate ``jobs`` on ``workers`` processes (default: one per job, at most the CPUs)."""
    workers = min(len(jobs), os.cpu_count() or 1) if workers is None else workers
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    jobs[0].data_dir.mkdir(parents=True, exist_ok=True)
    if workers == 1:
        return [generate_recording(j) for j in jobs]
    # fork where the platform has it: a spawned worker re-imports mtpgo.data (torch, PyG), which costs
    # more than a short recording; the workers run only numpy/pandas/SUMO, never torch
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(method)) as pool:
        return list(pool.map(generate_recording, jobs))


def synthesize_sites(
    family: str,
    sites: int,
    minutes: float,
    seed: int,
    out: Path,
    workers: int | None = None,
    first_id: int | None = None,
    traffic_seed: int | None = None,
    keep: Collection[int] | None = None,
) -> list[RecordingSummary]:
    """Generate one recording per site, each on its own site drawn from ``family``'s ranges.

    Args:
        family: a key of :data:`mtpgo.data.synth.sites.SITE_FAMILIES`.
        sites: number of sites (= recordings); site ``k`` has ``locationId`` = its recording id.
        minutes: total recorded time over all ``sites`` [min], an equal share each (also with ``keep``).
        seed: master seed: the sites come from :func:`~mtpgo.data.synth.sites.site_rngs`, the traffic
            from :func:`recording_seeds`; the same seed writes the same bytes.
        out: output directory (see the module docstring).
        workers: parallel processes (default: one per site, at most the number of CPUs).
        first_id: id of the first recording (default: highD 1, rounD 0).
        traffic_seed: seed of the traffic alone (default ``seed``): the same sites with other traffic.
        keep: recording ids to simulate (default all); the others are drawn but not simulated, so
            the kept sites are the same as in a full run.

    Raises:
        ValueError: unknown family, ``keep`` selects nothing, or the checks of :func:`synthesize`.
    """
    if family not in SITE_FAMILIES:
        raise ValueError(f"unknown site family {family!r}; valid: {', '.join(SITE_FAMILIES)}")
    kind = SITE_FAMILIES[family].kind
    num_frames = _frames_each(minutes, sites)
    first = FIRST_RECORDING_ID[kind] if first_id is None else first_id
    scenarios = [draw_site(family, rng, first + k) for k, rng in enumerate(site_rngs(seed, sites))]
    data_dir = Path(out) / "data"
    seeds = recording_seeds(seed if traffic_seed is None else traffic_seed, sites)
    jobs = [RecordingJob(s, first + k, seeds[k], num_frames, data_dir) for k, s in enumerate(scenarios)]
    if keep is not None:
        jobs = [j for j in jobs if j.recording_id in keep]
        scenarios = [s for s in scenarios if s.location_id in keep]
        if not jobs:
            raise ValueError(
                f"keep={sorted(keep)} selects none of the recording ids {first}..{first + sites - 1}"
            )
    summaries = _run(jobs, workers)
    if kind == "roundabout":
        locations = {str(s.location_id): site_info(s) for s in scenarios}
        (data_dir / LOCATIONS_FILE).write_text(json.dumps(locations, indent=2) + "\n")
    manifest = {
        "generator": "mtpgo data synth",
        "sumo": sumo_version(),
        "scenario": kind,
        "family": family,
        "ranges": dataclasses.asdict(SITE_FAMILIES[family].ranges),
        "seed": seed,
        "trafficSeed": seed if traffic_seed is None else traffic_seed,
        "minutes": minutes,
        "recordings": [
            {
                "recordingId": s.recording_id,
                "locationId": scn.location_id,
                "seed": s.seed,
                "numFrames": s.num_frames,
                "numTracks": s.num_tracks,
                "site": site_info(scn),
                "parameters": dataclasses.asdict(scn),
            }
            for s, scn in zip(summaries, scenarios, strict=True)
        ],
    }
    (Path(out) / "synth.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return summaries


def synthesize(
    scenario: Scenario,
    minutes: float,
    seed: int,
    out: Path,
    recordings: int = 4,
    workers: int | None = None,
    first_id: int | None = None,
) -> list[RecordingSummary]:
    """Generate ``recordings`` recordings that together last ``minutes`` minutes.

    Args:
        scenario: the scenario (a :class:`HighwayScenario` writes highD, a :class:`RoundaboutScenario` rounD).
        minutes: total recorded time over all recordings [min]; each recording gets an equal share.
        seed: master seed; recording ``k`` uses the ``k``-th of :func:`recording_seeds`.
        out: output directory (see the module docstring for the layout).
        recordings: number of recordings.
        workers: parallel processes (default: one per recording, at most the number of CPUs).
        first_id: id of the first recording (default: highD 1, rounD 0).

    Raises:
        ValueError: a non-positive ``minutes``, ``recordings`` or ``workers``, or recordings shorter
            than two frames.
    """
    num_frames = _frames_each(minutes, recordings)
    first = FIRST_RECORDING_ID[scenario.kind] if first_id is None else first_id
    data_dir = Path(out) / "data"
    seeds = recording_seeds(seed, recordings)
    jobs = [RecordingJob(scenario, first + k, seeds[k], num_frames, data_dir) for k in range(recordings)]
    summaries = _run(jobs, workers)
    site = site_info(scenario)
    if isinstance(scenario, RoundaboutScenario):
        # the roundabout centre where mtpgo.data.readers looks for it: {"<locationId>": {"centre": [x, y]}}
        locations = {str(scenario.location_id): site}
        (data_dir / LOCATIONS_FILE).write_text(json.dumps(locations, indent=2) + "\n")
    manifest = {
        "generator": "mtpgo data synth",
        "sumo": sumo_version(),
        "scenario": scenario.kind,
        "seed": seed,
        "minutes": minutes,
        "site": site,
        "recordings": [
            {
                "recordingId": s.recording_id,
                "seed": s.seed,
                "numFrames": s.num_frames,
                "numTracks": s.num_tracks,
            }
            for s in summaries
        ],
        "parameters": dataclasses.asdict(scenario),
    }
    (Path(out) / "synth.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return summaries
