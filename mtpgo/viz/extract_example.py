"""Extract one scene of a recording as a viewer example: a ``/predict`` body plus its ground truth.

The scene is chosen among those the project's preprocessing builds
(:func:`mtpgo.data.preprocess.recording_scenes`: same targets, neighbours and windows as training), and
written in the client's view of it: world-frame states (metres, y up) at 0.2 s, the recording's time
base (``frame / frameRate``), the road context, and a ``viewer`` key with the observed 5 s future of
every agent, the recording's background image (cropped and down-scaled next to the JSON) and, for
synthetic roundabouts, the island and ring radii. Run it as::

    python -m mtpgo.viz.extract_example --raw RAW --dataset round --out mtpgo/service/examples/roundabout.json
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np

from mtpgo.data.features import Road
from mtpgo.data.preprocess import GridTrack, PreprocessConfig, downsample, recording_scenes
from mtpgo.data.readers import Recording, find_recordings, read_recording
from mtpgo.datasets import LiveMapping, per_dataset
from mtpgo.scene import DATASETS, HISTORY_STEPS, HORIZON_STEPS, dataset_spec
from mtpgo.viz.background import crop_background, meters_per_pixel

__all__ = [
    "example_from_recording",
    "main",
    "road_json",
    "standard_split",
    "synth_manifest",
    "write_example",
]

log = logging.getLogger(__name__)

DATASET_ROAD: Final[LiveMapping[str, str]] = per_dataset(lambda d: d.road_type)
MAX_AGENTS: Final[int] = 6  # the default pick keeps files small: a few KB
MAX_EXTENT: Final[LiveMapping[str, float]] = per_dataset(lambda d: d.max_extent)  # [m] from the target
_ROUND = 2  # decimals of positions [m] and times [s] (times are multiples of 0.04 s)
_ROUND_DERIV = 2  # decimals of velocities, accelerations, headings


def synth_manifest(tracks_csv: Path) -> dict[str, Any]:
    """The SUMO generator's ``synth.json`` (in ``OUT/`` above ``OUT/data``), or ``{}`` for real data."""
    for folder in (tracks_csv.parent, tracks_csv.parent.parent):
        if (folder / "synth.json").is_file():
            return dict(json.loads((folder / "synth.json").read_text()))
    return {}


def standard_split(recording: Recording) -> dict[str, Any]:
    """Which split of the project's standard data sets the recording is in (``{}`` if not one of them).

    Reads ``standard.json`` of :mod:`mtpgo.training.standard` (``DIR/standard.json`` above
    ``DIR/raw/<dataset>/data``).
    """
    for folder in recording.files[0].parents[:4]:
        path = folder / "standard.json"
        if path.is_file():
            entry = json.loads(path.read_text()).get(recording.dataset, {})
            for split, ids in (entry.get("recordings") or {}).items():
                if recording.recording_id in ids:
                    return {"standard_set": entry.get("spec"), "split": split}
    return {}


def road_json(road: Road) -> dict[str, Any]:
    """The wire form (``SceneInput.road``) of a road context of the data pipeline."""
    return road.wire_json()


def _state(row: np.ndarray, t: float) -> dict[str, float]:
    x, y, vx, vy, ax, ay, psi = (float(v) for v in row)
    keys = ("vx", "vy", "ax", "ay", "heading")
    out = {"t": round(t, _ROUND), "x": round(x, _ROUND), "y": round(y, _ROUND)}
    return out | {k: round(v, _ROUND_DERIV) for k, v in zip(keys, (vx, vy, ax, ay, psi), strict=True)}


def _agent_json(gt: GridTrack, g: int, steps: int, time_of: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """The agent's wire form (contiguous observed history ending at ``g``) and its ground truth."""
    hist, present = gt.window(g - steps + 1, steps)
    first = steps - 1
    while first > 0 and present[first - 1]:
        first -= 1
    history = [_state(hist[k], time_of(g - steps + 1 + k)) for k in range(first, steps)]
    fut, fut_present = gt.window(g + 1, HORIZON_STEPS)
    future = [
        [round(time_of(g + 1 + k), _ROUND), round(float(fut[k, 0]), _ROUND), round(float(fut[k, 1]), _ROUND)]
        for k in range(HORIZON_STEPS)
        if fut_present[k]
    ]
    t = gt.track
    agent = {
        "id": t.track_id,
        "class": t.agent_class,
        "length": round(t.length, 2),
        "width": round(t.width, 2),
        "history": history,
    }
    return agent, {"id": t.track_id, "future": future}


def _manoeuvres(gt: GridTrack, g: int) -> bool:
    """Whether a target manoeuvres over its future: turns by 0.5 rad or moves 1.5 m sideways in y."""
    fut, present = gt.window(g, HORIZON_STEPS + 1)
    if present.sum() < 2:
        return False
    psi = np.unwrap(fut[present, 6])
    y = fut[present, 1]
    return bool(abs(psi[-1] - psi[0]) > 0.5 or abs(y[-1] - y[0]) > 1.5)


def example_from_recording(
    recording: Recording,
    *,
    frame: int | None = None,
    track: int | None = None,
    stride: int = 5,
    max_agents: int = MAX_AGENTS,
    max_extent: float | None = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """One scene of ``recording`` as a viewer example.

    Args:
        recording: a recording read by :func:`mtpgo.data.readers.read_recording`.
        frame: raw frame of the prediction time; with ``track``, selects the scene exactly.
        track: track id of the target.
        stride: prediction every ``stride`` grid steps (as in preprocessing).
        max_agents: without ``frame``/``track``, pick among scenes of at most this many agents...
        max_extent: ... all within this distance [m] of the target at t0 (so that the scene reads well),
            every agent observed over the whole history window (default: :data:`MAX_EXTENT`).

    Returns:
        ``(doc, manifest)``: the scene file (``{"scenes": [scene]}``, the scene with its ``viewer`` key)
        and the generator's ``synth.json`` (empty for real recordings).

    Raises:
        ValueError: no scene matches (the message lists how many there are).
    """
    dataset = recording.dataset
    max_extent = MAX_EXTENT[dataset] if max_extent is None else max_extent
    scenes = recording_scenes(recording, PreprocessConfig(dataset=dataset, stride=stride))
    f0, factor, grid = downsample(recording)
    by_id = {gt.track.track_id: gt for gt in grid}
    if frame is not None or track is not None:
        chosen = [
            s
            for s in scenes
            if (frame is None or int(s.frame) == frame)
            and (track is None or int(s.track_id[s.is_target][0]) == track)
        ]
        if not chosen:
            raise ValueError(f"no scene with frame={frame} track={track} among the {len(scenes)} scenes")
    else:  # the busiest compact scene with full histories, with a manoeuvring target, the earliest

        def extent(s: Any) -> float:
            return float(s.x[:, -1, :2].abs().max())  # scene frame: target at 0

        chosen = [
            s
            for s in scenes
            if int(s.num_nodes) <= max_agents and extent(s) <= max_extent and bool(s.hist_mask.all())
        ]

    def score(s: Any) -> tuple[int, bool, int]:
        g = (int(s.frame) - f0) // factor
        target = int(s.track_id[s.is_target][0])
        return (int(s.num_nodes), _manoeuvres(by_id[target], g), -int(s.frame))

    if not chosen:
        raise ValueError(
            f"recording {recording.recording_id} has no scene of at most {max_agents} agents within "
            f"{max_extent} m of the target ({len(scenes)} scenes)"
        )
    best = max(chosen, key=score)
    g = (int(best.frame) - f0) // factor
    steps = HISTORY_STEPS[dataset]
    time_of = lambda step: (f0 + step * factor) / recording.frame_rate  # noqa: E731
    target_first = best.is_target.long().argsort(descending=True, stable=True)  # the target, then the rest
    ids = [int(best.track_id[i]) for i in target_first]
    pairs = [_agent_json(by_id[i], g, steps, time_of) for i in ids]
    target = by_id[ids[0]].track
    manifest = synth_manifest(recording.files[0])
    site = manifest.get("site", {})
    kind = "synthetic " if manifest else ""
    scene_id = f"{dataset}-{recording.recording_id:02d}-f{int(best.frame)}-t{ids[0]}"
    split = standard_split(recording)
    where = f" ({split['split']} set)" if split else ""
    viewer: dict[str, Any] = {
        "source": {
            "title": f"{kind}{DATASET_ROAD[dataset]}{where}, recording {recording.recording_id:02d}, "
            f"frame {int(best.frame)}, {len(ids)} agents",
            "dataset": dataset,
            "recording": recording.recording_id,
            "frame": int(best.frame),
            "target_track": ids[0],
            "generator": manifest.get("generator"),
            "synth": {k: manifest[k] for k in ("scenario", "seed", "minutes") if k in manifest},
        }
        | split,
        "ground_truth": [truth for _, truth in pairs],
    }
    if "innerRadius" in site and "outerRadius" in site:
        viewer["ring"] = [float(site["innerRadius"]), float(site["outerRadius"])]
    scene = {
        "id": scene_id,
        "road": road_json(recording.road_for(target)),
        "y_axis": "up",
        "target": ids[0],
        "agents": [agent for agent, _ in pairs],
        "viewer": viewer,
    }
    return {"scenes": [scene], "options": {"covariances": True}}, manifest


def write_example(
    raw: Path, dataset: str, out: Path, *, recording: int | None = None, **pick: Any
) -> dict[str, Any]:
    """Read a recording under ``raw``, extract one scene, write ``out`` (JSON) and its background PNG.

    Args:
        raw: folder of the recordings (``NN_tracks.csv`` ..., or its ``data/``).
        dataset: a registered data set (``highd``, ``round``).
        out: the JSON file to write; the image goes next to it as ``<stem>.png``.
        recording: recording number (default: the first).
        **pick: ``frame``, ``track``, ``stride`` of :func:`example_from_recording`.

    Returns:
        The written document.
    """
    dataset_spec(dataset)  # a clear error for an unknown one
    files = find_recordings(raw, dataset)
    if recording is not None:
        files = [f for f in files if int(f.prefix) == recording]
    if not files:
        raise ValueError(f"no {dataset} recording {recording if recording is not None else ''} under {raw}")
    rec = read_recording(files[0], dataset)
    doc, manifest = example_from_recording(rec, **pick)
    scene = doc["scenes"][0]
    out.parent.mkdir(parents=True, exist_ok=True)
    background = crop_background(rec, scene, meters_per_pixel(rec, manifest), out.with_suffix(".png"))
    if background is not None:
        scene["viewer"]["background"] = background
    out.write_text(json.dumps(doc, separators=(",", ":")) + "\n")
    return doc


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mtpgo.viz.extract_example``: write one example scene file."""
    parser = argparse.ArgumentParser(
        prog="python -m mtpgo.viz.extract_example", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--raw", required=True, type=Path, help="folder of the recordings (or its data/)")
    parser.add_argument("--dataset", required=True, choices=DATASETS)
    parser.add_argument("--out", required=True, type=Path, help="scene file to write (.json)")
    parser.add_argument("--recording", type=int, help="recording number (default: the first)")
    parser.add_argument("--frame", type=int, help="raw frame of the prediction time")
    parser.add_argument("--track", type=int, help="track id of the target")
    parser.add_argument("--max-agents", type=int, default=MAX_AGENTS, help="agents at most (default pick)")
    parser.add_argument("--max-extent", type=float, help="[m] from the target at most (default by dataset)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    doc = write_example(
        args.raw,
        args.dataset,
        args.out,
        recording=args.recording,
        frame=args.frame,
        track=args.track,
        max_agents=args.max_agents,
        max_extent=args.max_extent,
    )
    scene = doc["scenes"][0]
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes): {scene['viewer']['source']['title']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
