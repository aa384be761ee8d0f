"""The site-diverse corpus (``mtpgo data corpus``) and its leave-site-out test sets.

Per road type (data set ``highd`` / ``round``) the corpus has five parts (:data:`CORPUS_SETS`), each a
``mtpgo data synth --sites`` run prepared by ``mtpgo data prepare``:

- ``train``: the training sites (one recording each), split *by site* into train and val;
- ``heldout``: other traffic on the training split's sites (the held-out-recordings test set);
- ``unseen``: new sites drawn from the training ranges (another seed): the unseen-site test set;
- ``ood``: sites drawn outside the training ranges (the ``-out`` site families);
- ``calib``: more new sites from the training ranges (a seed of their own), neither trained, selected
  nor tested on: what the post-hoc calibration is fitted on (:func:`calibration_split`).

No site of a test set is in the train split or in ``calib``: ``heldout`` simulates only the train
split's sites (``split_recordings`` is deterministic, so it is known before anything is simulated),
``unseen``, ``ood`` and ``calib`` draw their own. Layout of ``DIR`` (default ``data_cache/corpus``,
git-ignored)::

    DIR/raw/<set>/<dataset>/synth.json, data/...     the recordings (sites and parameters in synth.json)
    DIR/cache/<set>/<dataset>/{train,val,test}.pt    scene caches (``--data`` of train / evaluate)
    DIR/cache/<set>/<dataset>/sites.json             {"<recordingId>": site geometry} of those scenes
    DIR/corpus.json                                  spec, sizes and timings of every part
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Final

from mtpgo.data.cache import load_manifest, prepare, split_recordings
from mtpgo.data.preprocess import PreprocessConfig
from mtpgo.data.synth.generate import FIRST_RECORDING_ID
from mtpgo.data.synth.sites import SITE_FAMILIES
from mtpgo.datasets import LiveMapping, per_dataset
from mtpgo.scene import DATASETS, dataset_spec

__all__ = [
    "CORPUS",
    "CORPUS_CONTEXT",
    "CORPUS_SETS",
    "DEFAULT_CORPUS_ROOT",
    "CorpusPart",
    "build_corpus",
    "calibration_split",
    "corpus_cache",
]

log = logging.getLogger(__name__)

DEFAULT_CORPUS_ROOT: Final[Path] = Path(__file__).resolve().parents[2] / "data_cache" / "corpus"
# road context the corpus is prepared in: the one that does not depend on the site's orientation or size
CORPUS_CONTEXT: Final[LiveMapping[str, str]] = per_dataset(lambda d: d.corpus_context)
TRAIN_SPLIT: Final[tuple[float, float, float]] = (0.85, 0.15, 0.0)  # by site: no test split
TEST_ONLY: Final[tuple[float, float, float]] = (0.0, 0.0, 1.0)


@dataclass(frozen=True)
class CorpusPart:
    """One part of the corpus for one data set.

    Args:
        family: site family (:data:`mtpgo.data.synth.sites.SITE_FAMILIES`).
        sites: number of sites (one recording each).
        minutes: recorded minutes per site.
        seed: site seed; ``heldout`` shares ``train``'s and draws the traffic from ``traffic_seed``.
        traffic_seed: traffic seed (``None``: ``seed``).
        split: train/val/test fractions of the recordings (= sites) for ``mtpgo data prepare``.
    """

    family: str
    sites: int
    minutes: float
    seed: int
    traffic_seed: int | None = None
    split: tuple[float, float, float] = TEST_ONLY


def _parts(kind: str, base: int) -> dict[str, CorpusPart]:
    return {
        "train": CorpusPart(kind, 60, 2.0, base, split=TRAIN_SPLIT),
        "heldout": CorpusPart(kind, 60, 0.5, base, traffic_seed=base + 1),
        "unseen": CorpusPart(kind, 20, 1.0, base + 2),
        "ood": CorpusPart(f"{kind}-out", 12, 1.0, base + 3),
        "calib": CorpusPart(kind, 40, 1.0, base + 4),
    }


# the standard corpus: (set, dataset) -> part; 60 training sites x 2 min = 2 h per road type
CORPUS: Final[dict[str, dict[str, CorpusPart]]] = {
    "round": _parts("roundabout", 1400),
    "highd": _parts("highway", 1500),
}
CORPUS_SETS: Final[tuple[str, ...]] = ("train", "heldout", "unseen", "ood", "calib")
SPLIT_SEED: Final[int] = 0
STRIDE: Final[int] = 5


def corpus_cache(root: Path, part: str) -> Path:
    """The scene-cache root of one corpus part (``--data`` of ``mtpgo train`` / ``mtpgo evaluate``)."""
    if part not in CORPUS_SETS:
        raise ValueError(f"unknown corpus set {part!r}; valid: {', '.join(CORPUS_SETS)}")
    return Path(root) / "cache" / part


def calibration_split(root: Path, dataset: str) -> tuple[Path, str, str]:
    """Where a model of ``dataset`` trained on the corpus ``root`` is calibrated: (cache, split, label).

    The ``calib`` sites (its test split; label ``calib``): 40 sites that neither training nor model
    selection saw. The 9 val sites chose the epoch, and 9 sites are too few for a fit to the coverage
    of a 50 % region, which differs by about 0.1 from site to site (docs/calibration.md). A corpus
    built before that part has the val split instead (label ``val``), with a warning.
    """
    calib = corpus_cache(root, "calib")
    if (calib / dataset / "test.pt").is_file():
        return calib, "test", "calib"
    log.warning("%s: no calib sites of %s; calibrating on the val sites (`mtpgo data corpus`)", root, dataset)
    return corpus_cache(root, "train"), "val", "val"


def _scaled(part: CorpusPart, fraction: float) -> CorpusPart:
    return replace(part, sites=max(2, round(part.sites * fraction)))


def _train_sites(dataset: str, train: CorpusPart) -> list[int]:
    """Recording ids of the train split of the ``train`` part (what ``prepare`` will pick)."""
    first = FIRST_RECORDING_ID[dataset_spec(dataset).road_type]
    return split_recordings(range(first, first + train.sites), train.split, SPLIT_SEED)["train"]


def _stale_ranges(raw: Path, family: str) -> bool:
    """Whether the recordings of ``raw`` are to be generated again.

    True when ``raw`` holds no recordings, or recordings drawn from other ranges than ``family``'s
    today (the generator gained a range, e.g. ramps).
    """
    path = raw / "synth.json"
    if not path.is_file():
        return True
    current = json.loads(json.dumps(asdict(SITE_FAMILIES[family].ranges)))
    return bool(json.loads(path.read_text()).get("ranges") != current)


def _generate(dataset: str, name: str, part: CorpusPart, raw: Path, train: CorpusPart, workers: int) -> None:
    from mtpgo.data.synth.generate import synthesize_sites

    keep = _train_sites(dataset, train) if name == "heldout" else None
    synthesize_sites(
        part.family,
        part.sites,
        part.minutes * part.sites,
        part.seed,
        raw,
        workers,
        traffic_seed=part.traffic_seed,
        keep=keep,
    )


def _write_sites(raw: Path, cache: Path, dataset: str) -> None:
    manifest = json.loads((raw / "synth.json").read_text())
    sites = {str(r["recordingId"]): r["site"] for r in manifest["recordings"]}
    (cache / dataset / "sites.json").write_text(json.dumps(sites, indent=2) + "\n")


def build_corpus(
    root: Path = DEFAULT_CORPUS_ROOT,
    datasets: Sequence[str] = DATASETS,
    fraction: float = 1.0,
    workers: int = 1,
) -> dict[str, Any]:
    """Generate and prepare what is missing of the corpus.

    Cached: a part whose spec is unchanged and whose recordings exist is not generated again, and
    ``prepare`` skips a current cache.

    Args:
        root: corpus folder (see the module docstring).
        datasets: which road types.
        fraction: share of the sites of every part (at least 2 each; minutes per site unchanged), to
            measure the generation speed or for tests.
        workers: processes of the SUMO runs and of ``prepare``.

    Returns:
        The ``corpus.json`` content: per data set and part the spec, ``generate_s``, ``prepare_s``,
        the scene counts and the recorded minutes.

    Raises:
        ValueError: unknown dataset, or ``fraction`` not in (0, 1].
    """
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must lie in (0, 1], got {fraction}")
    path = Path(root) / "corpus.json"
    facts: dict[str, Any] = json.loads(path.read_text()) if path.is_file() else {}
    for dataset in datasets:
        if dataset not in CORPUS:
            raise ValueError(f"unknown dataset {dataset!r}; valid: {', '.join(CORPUS)}")
        parts = {name: _scaled(p, fraction) for name, p in CORPUS[dataset].items()}
        for name, part in parts.items():
            raw = Path(root) / "raw" / name / dataset
            entry = dict(facts.get(dataset, {}).get(name, {}))
            spec = json.loads(json.dumps(asdict(part)))  # as corpus.json holds it (lists, not tuples)
            if entry.get("spec") != spec or _stale_ranges(raw, part.family):
                log.info("corpus: generating %s/%s (%d %s sites)", name, dataset, part.sites, part.family)
                shutil.rmtree(raw, ignore_errors=True)  # no recordings of an older spec may stay
                start = time.perf_counter()
                _generate(dataset, name, part, raw, parts["train"], workers)
                entry = {"spec": spec, "generate_s": round(time.perf_counter() - start, 2)}
            start = time.perf_counter()
            config = PreprocessConfig(
                dataset=dataset,
                stride=STRIDE,
                seed=SPLIT_SEED,
                split=part.split,
                context=CORPUS_CONTEXT[dataset],
            )
            cache = corpus_cache(root, name)
            manifest = prepare(raw, cache, config, workers=workers)
            if not manifest.get("cached"):
                entry["prepare_s"] = round(time.perf_counter() - start, 2)
            _write_sites(raw, cache, dataset)
            stored = load_manifest(cache, dataset) or {}
            synth = json.loads((raw / "synth.json").read_text())
            entry["recordings"] = stored.get("recordings")
            entry["samples"] = stored.get("samples")
            entry["minutes"] = round(sum(r["numFrames"] for r in synth["recordings"]) / 25.0 / 60.0, 2)
            entry["tracks"] = sum(r["numTracks"] for r in synth["recordings"])
            entry["description"] = SITE_FAMILIES[part.family].description
            facts.setdefault(dataset, {})[name] = entry
            Path(root).mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(facts, indent=2) + "\n")
    return facts
