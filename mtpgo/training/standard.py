"""The project's standard synthetic data sets (SUMO, via ``mtpgo data synth``) and their scene cache.

Both are small on purpose: one model trains on them in minutes on a 2-core machine. Every number is
fixed here, so anyone regenerates byte-identical recordings (same SUMO version) with::

    mtpgo data synth --scenario roundabout --minutes 8 --recordings 8 --seed 2023 --out DIR/raw/round
    mtpgo data prepare --dataset round --raw DIR/raw/round --out DIR/cache --seed 0

(and likewise ``highway``/``highd``), which is what :func:`ensure_standard` does when they are missing.
Recordings are split 70/15/15 by recording (``mtpgo data prepare``'s default), so no track is in two
splits. Layout of ``DIR`` (default ``data_cache/standard``, git-ignored)::

    DIR/raw/<dataset>/data/NN_*.csv, NN_*.png   the recordings (synth.json beside data/)
    DIR/cache/<dataset>/{train,val,test}.pt     the scene cache (manifest.json beside)
    DIR/standard.json                           spec, generation time and split sizes per dataset
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

from mtpgo.data.cache import load_manifest, prepare
from mtpgo.data.preprocess import PreprocessConfig
from mtpgo.scene import DATASETS

__all__ = ["DEFAULT_ROOT", "STANDARD", "StandardSpec", "cache_dir", "ensure_standard", "standard_facts"]

log = logging.getLogger(__name__)

DEFAULT_ROOT: Final[Path] = Path(__file__).resolve().parents[2] / "data_cache" / "standard"


@dataclass(frozen=True)
class StandardSpec:
    """How one standard data set is generated and prepared.

    Args:
        dataset: ``highd`` or ``round``.
        scenario: the SUMO scenario of ``mtpgo data synth`` (``highway`` or ``roundabout``).
        minutes: total recorded minutes over all recordings.
        recordings: number of recordings (the unit of the train/val/test split).
        seed: master seed of the generator (per-recording seeds derive from it).
        split_seed: seed of the recording-level split of ``mtpgo data prepare``.
        stride: one prediction every ``stride`` down-sampled frames (5 = every second).
    """

    dataset: str
    scenario: str
    minutes: float
    recordings: int
    seed: int
    split_seed: int = 0
    stride: int = 5


STANDARD: Final[dict[str, StandardSpec]] = {
    "round": StandardSpec("round", "roundabout", minutes=8.0, recordings=8, seed=2023),
    "highd": StandardSpec("highd", "highway", minutes=10.0, recordings=8, seed=2023),
}


def cache_dir(root: Path = DEFAULT_ROOT) -> Path:
    """The scene-cache root of the standard data sets (``--data`` of ``mtpgo train``)."""
    return Path(root) / "cache"


def standard_facts(root: Path = DEFAULT_ROOT) -> dict[str, Any]:
    """Contents of ``root/standard.json`` (empty if nothing was generated yet)."""
    path = Path(root) / "standard.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def _generate(spec: StandardSpec, raw: Path) -> float:
    from mtpgo.data.synth.generate import synthesize
    from mtpgo.data.synth.scenarios import get_scenario

    start = time.perf_counter()
    synthesize(get_scenario(spec.scenario), spec.minutes, spec.seed, raw, spec.recordings, 1, None)
    return time.perf_counter() - start


def ensure_standard(datasets: Sequence[str] | None = None, root: Path = DEFAULT_ROOT) -> dict[str, Any]:
    """Generate (``mtpgo data synth``) and prepare (``mtpgo data prepare``) what is missing.

    Of ``datasets`` (``None``: every data set with a standard set, in registry order).

    Returns:
        The updated ``standard.json`` content: per dataset the spec, ``generate_s``, ``prepare_s``
        and the split sizes.

    Raises:
        ValueError: unknown dataset.
    """
    facts = standard_facts(root)
    for name in [d for d in DATASETS if d in STANDARD] if datasets is None else datasets:
        if name not in STANDARD:
            raise ValueError(f"unknown dataset {name!r}; valid: {', '.join(STANDARD)}")
        spec = STANDARD[name]
        raw = Path(root) / "raw" / name
        entry = dict(facts.get(name, {}))
        if entry.get("spec") != asdict(spec) or not (raw / "data").is_dir():
            log.info("generating the standard %s data set (%s)", name, spec)
            entry = {
                "spec": asdict(spec),
                "generator": "mtpgo data synth",
                "generate_s": _generate(spec, raw),
            }
        start = time.perf_counter()
        config = PreprocessConfig(dataset=name, stride=spec.stride, seed=spec.split_seed)
        manifest = prepare(raw, cache_dir(root), config, workers=1)
        if not manifest.get("cached"):
            entry["prepare_s"] = round(time.perf_counter() - start, 2)
        stored = load_manifest(cache_dir(root), name) or {}
        entry["samples"] = stored.get("samples")
        entry["recordings"] = stored.get("recordings")
        entry["tracks"] = stored.get("tracks")
        entry["generate_s"] = round(float(entry.get("generate_s", 0.0)), 2)
        facts[name] = entry
        Path(root).mkdir(parents=True, exist_ok=True)
        (Path(root) / "standard.json").write_text(json.dumps(facts, indent=2) + "\n")
    return facts
