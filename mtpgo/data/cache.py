"""The on-disk scene cache: ``prepare`` recordings once, ``load_split`` them many times.

Layout: ``CACHE_DIR/<dataset>/{train,val,test}.pt`` (collated tensors, see :mod:`mtpgo.data.dataset`;
``torch.load(..., weights_only=True)`` reads them) and ``manifest.json`` (parameters, input files,
recordings per split, sample counts, road context, cache key). The key is a BLAKE2b hash of the
preprocessing parameters, the roundabout centre override and every input CSV's name and content; a
``prepare`` whose key matches the manifest does no work.

The split is by recording: each recording (hence each of its tracks) lands in exactly one split.
"""

from __future__ import annotations

import hashlib
import json
import logging
import multiprocessing
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from mtpgo.data.dataset import SceneDataset, collate_scenes
from mtpgo.data.preprocess import PreprocessConfig, recording_scenes
from mtpgo.data.readers import LOCATIONS_FILE, RecordingFiles, find_recordings, read_recording, reader_for
from mtpgo.scene import dataset_spec, default_context

__all__ = ["SPLITS", "cache_key", "load_manifest", "load_split", "prepare", "split_recordings"]

log = logging.getLogger(__name__)

SPLITS: tuple[str, ...] = ("train", "val", "test")
MANIFEST = "manifest.json"


def split_recordings(
    recording_ids: Sequence[int], fractions: Sequence[float], seed: int
) -> dict[str, list[int]]:
    """Assign recordings to train/val/test: a seeded shuffle cut by ``fractions``.

    Every split with a positive fraction gets at least one recording, and the others are rounded so that
    the counts sum to the number of recordings. The result depends only on the sorted ids and the seed.

    Raises:
        ValueError: duplicate ids, or fewer recordings than splits with a positive fraction.
    """
    ids = sorted(int(i) for i in recording_ids)
    if len(set(ids)) != len(ids):
        raise ValueError(f"recording ids must be unique, got {ids}")
    wanted = [i for i, f in enumerate(fractions) if f > 0]
    if len(ids) < len(wanted):
        names = [SPLITS[i] for i in wanted]
        raise ValueError(
            f"{len(ids)} recording(s) cannot fill the splits {names}: need at least {len(wanted)}"
        )
    counts = [0] * len(SPLITS)
    for i in wanted:
        counts[i] = 1
    for _ in range(len(ids) - len(wanted)):  # give each further recording to the split furthest below target
        deficit = [
            fractions[i] * len(ids) - counts[i] if i in wanted else -np.inf for i in range(len(SPLITS))
        ]
        counts[int(np.argmax(deficit))] += 1
    order = np.random.default_rng(seed).permutation(len(ids))
    shuffled = [ids[k] for k in order]
    out, start = {}, 0
    for name, count in zip(SPLITS, counts, strict=True):
        out[name] = sorted(shuffled[start : start + count])
        start += count
    return out


def _digest(path: Path) -> str:
    h = hashlib.blake2b(digest_size=16)
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def cache_key(
    config: PreprocessConfig, files: Sequence[RecordingFiles], centre: tuple[float, float] | None = None
) -> str:
    """Hash of the parameters, the centre override and the name and content of every input CSV."""
    h = hashlib.blake2b(digest_size=16)
    h.update(json.dumps({"config": config.as_dict(), "centre": centre}, sort_keys=True).encode())
    uses_locations = reader_for(config.dataset).uses_locations
    for rec in files:
        for path in rec.csvs:
            h.update(f"{path.name}:{_digest(path)};".encode())
        locations = rec.tracks.parent / LOCATIONS_FILE
        if uses_locations and locations.is_file():
            h.update(f"locations:{_digest(locations)};".encode())
    return h.hexdigest()


def _process(job: tuple[RecordingFiles, PreprocessConfig, tuple[float, float] | None]) -> dict[str, Any]:
    """Worker: one recording -> its collated scenes and facts."""
    files, config, centre = job
    torch.set_num_threads(1)
    recording = read_recording(files, config.dataset, centre)
    scenes = recording_scenes(recording, config)
    return {
        "recording_id": recording.recording_id,
        "prefix": files.prefix,
        "tracks": len(recording.tracks),
        "roads": {str(k): r.to_json() for k, r in recording.roads.items()},
        "collated": collate_scenes(scenes, config.dataset),
    }


def load_manifest(cache_dir: Path, dataset: str) -> dict[str, Any] | None:
    """The manifest of ``CACHE_DIR/<dataset>``, or ``None`` if there is none."""
    path = Path(cache_dir) / dataset / MANIFEST
    return json.loads(path.read_text()) if path.is_file() else None


def prepare(
    raw: Path,
    cache_dir: Path,
    config: PreprocessConfig,
    *,
    centre: tuple[float, float] | None = None,
    workers: int | None = None,
    force: bool = False,
) -> dict[str, Any]:
    """Preprocess every recording under ``raw`` into ``CACHE_DIR/<dataset>`` unless the cache is current.

    Args:
        raw: the provider's folder (recordings in it or in its ``data/``).
        cache_dir: cache root.
        config: preprocessing parameters.
        centre: roundabout centre override for every recording (rounD).
        workers: processes across recordings (default: CPUs, at most one per recording).
        force: rebuild even if the key matches.

    Returns:
        The manifest, with ``cached`` True if nothing had to be done.
    """
    files = find_recordings(Path(raw), config.dataset)
    key = cache_key(config, files, centre)
    out = Path(cache_dir) / config.dataset
    manifest = load_manifest(cache_dir, config.dataset)
    current = manifest is not None and manifest.get("key") == key
    if current and not force and all((out / f"{s}.pt").is_file() for s in SPLITS):
        assert manifest is not None
        log.info("cache hit: %s (key %s)", out, key[:12])
        return manifest | {"cached": True}
    start = time.perf_counter()
    jobs = [(f, config, centre) for f in files]
    n_workers = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
    desc = f"prepare {config.dataset}"
    if n_workers == 1:
        results = [_process(j) for j in tqdm(jobs, desc=desc, unit="rec")]
    else:
        with multiprocessing.get_context("spawn").Pool(n_workers) as pool:
            results = list(tqdm(pool.imap(_process, jobs), total=len(jobs), desc=desc, unit="rec"))
    by_id = {r["recording_id"]: r for r in results}
    if len(by_id) != len(results):
        raise ValueError(f"recording ids are not unique across files: {[r['recording_id'] for r in results]}")
    splits = split_recordings(list(by_id), config.split, config.seed)
    out.mkdir(parents=True, exist_ok=True)
    (out / MANIFEST).unlink(missing_ok=True)  # an interrupted rebuild must not look current
    samples = {}
    for name, ids in splits.items():
        tensors: dict[str, Tensor] = collate_scenes([by_id[i]["collated"] for i in ids], config.dataset)
        tmp = out / f".{name}.pt.tmp"
        torch.save(tensors, tmp)
        tmp.replace(out / f"{name}.pt")
        samples[name] = len(tensors["ptr"]) - 1
    manifest = {
        "dataset": config.dataset,
        "context": config.context,
        "key": key,
        "config": config.as_dict(),
        "centre_override": centre,
        "raw": str(Path(raw).resolve()),
        "files": [str(p) for f in files for p in f.csvs],
        "recordings": splits,
        "samples": samples,
        "tracks": {str(r["recording_id"]): r["tracks"] for r in results},
        "roads": {str(r["recording_id"]): r["roads"] for r in results},
        "seconds": round(time.perf_counter() - start, 2),
    }
    (out / MANIFEST).write_text(json.dumps(manifest, indent=2))
    log.info("prepared %s: %s scenes in %.1f s", out, samples, manifest["seconds"])
    return manifest | {"cached": False}


def load_split(cache_dir: Path, dataset: str, split: str, context: str | None = None) -> SceneDataset:
    """The scenes of ``split`` of ``dataset`` from a cache written by :func:`prepare`.

    Raises:
        ValueError: ``context`` is given and the cache holds scenes of another road context.
    """
    if context is not None:
        manifest = load_manifest(cache_dir, dataset) or {}
        held = default_context(dataset, manifest.get("context"))
        if held != default_context(dataset, context):
            raise ValueError(
                f"{Path(cache_dir) / dataset}: the scenes have road context {held!r}, "
                f"the model reads {context!r}"
            )
    dataset_spec(dataset)  # a clear error for an unknown one
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid: {', '.join(SPLITS)}")
    path = Path(cache_dir) / dataset / f"{split}.pt"
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: no cached split; run `mtpgo data prepare --dataset {dataset} ...` first"
        )
    return SceneDataset(torch.load(path, weights_only=True), dataset)
