"""Leave-site-out scoring: a model on the corpus's test sets, and the generalisation-gap table.

:func:`evaluate_test_sets` scores a model on the test sets of :mod:`mtpgo.data.corpus` (``mtpgo
evaluate --corpus``, ``mtpgo reproduce --corpus``); the store keeps the result as the sidecar's
``test_sets``. :func:`generalisation_section` is the ``docs/results.md`` table that sets the ADE on
unseen sites beside the ADE on held-out recordings of the sites the model was trained on: the corpus's
``heldout`` set for a model trained on the corpus, else the entry's own test split (held-out
recordings of the standard data's one site).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

from mtpgo.models.predictor import MTPGO

__all__ = ["TEST_SETS", "evaluate_test_sets", "generalisation_section", "score_store"]

log = logging.getLogger(__name__)

# corpus set -> what it measures (the corpus's non-training parts, see mtpgo.data.corpus)
TEST_SETS: Final[dict[str, str]] = {
    "heldout": "held-out recordings of the corpus's training sites",
    "unseen": "unseen sites drawn from the training ranges",
    "ood": "out-of-range sites",
}


def evaluate_test_sets(
    model: MTPGO, corpus: Path, heldout: bool = False, batch_size: int = 128
) -> dict[str, dict[str, Any]]:
    """The metrics of ``model`` on the test split of every corpus test set that is built.

    Args:
        model: the model (its ``config.dataset`` picks the road type).
        corpus: the corpus folder of ``mtpgo data corpus``.
        heldout: also score the ``heldout`` set; only meaningful for a model trained on the corpus's
            ``train`` set (its sites are those).
        batch_size: scenes per forward pass.

    Returns:
        ``{set: {"metrics", "metrics_target", "scenes"}}`` for the sets whose cache exists.

    Raises:
        ValueError: none of the wanted test sets is built for this data set.
    """
    from mtpgo.data.cache import load_split
    from mtpgo.data.corpus import corpus_cache
    from mtpgo.training.evaluate import evaluate_model

    dataset = model.config.dataset
    out: dict[str, dict[str, Any]] = {}
    for name in TEST_SETS:
        cache = corpus_cache(corpus, name)
        if (name == "heldout" and not heldout) or not (cache / dataset / "test.pt").is_file():
            continue
        data = load_split(cache, dataset, "test", model.config.reads_context)
        metrics = evaluate_model(model, data, batch_size)
        out[name] = {"metrics": metrics["all"], "metrics_target": metrics["target"], "scenes": len(data)}
    if not out:
        raise ValueError(f"{corpus}: no corpus test set of {dataset} is built; run `mtpgo data corpus`")
    return out


def score_store(store: Path, corpus: Path, model_ids: Sequence[str] = ()) -> list[str]:
    """Score store entries (``model_ids``, else every one) on the corpus's test sets into their sidecars.

    An entry whose features are in another road context than the corpus's scenes is skipped (the
    paper-context roundabout models on a ring corpus), as is one whose sidecar already has results.

    Returns:
        The ids scored.
    """
    from mtpgo.data.cache import load_manifest
    from mtpgo.data.corpus import corpus_cache
    from mtpgo.models.build import load_checkpoint
    from mtpgo.scene import default_context
    from mtpgo.training.store import entry_paths, read_entries, update_sidecar

    scored = []
    for model_id, sidecar in read_entries(store).items():
        if (model_ids and model_id not in model_ids) or sidecar.get("test_sets"):
            continue
        model, _ = load_checkpoint(entry_paths(store, model_id)[0])
        dataset, wanted = model.config.dataset, model.config.reads_context
        held = (load_manifest(corpus_cache(corpus, "unseen"), dataset) or {}).get("context")
        if wanted is not None and default_context(dataset, held) != wanted:
            log.info("%s: reads %s features, the corpus holds %s scenes; not scored", model_id, wanted, held)
            continue
        heldout = ((sidecar.get("training") or {}).get("data") or {}).get("source") == "corpus"
        update_sidecar(store, model_id, {"test_sets": evaluate_test_sets(model, corpus, heldout=heldout)})
        log.info("%s: scored on %s", model_id, corpus)
        scored.append(model_id)
    return scored


def _ade(block: dict[str, Any] | None) -> float:
    return math.nan if block is None else float(block["metrics"]["ade"])


def _fmt(value: float) -> str:
    return "—" if not math.isfinite(value) else f"{value:.2f}"


def generalisation_section(entries: dict[str, dict[str, Any]]) -> list[str]:
    """The results' Markdown section: per store entry the ADE (all agents) on held-out recordings of
    its training sites, on unseen sites, their ratio (the generalisation gap) and on out-of-range sites."""
    head = ["## Generalisation to unseen sites", ""]
    scored = {k: v for k, v in sorted(entries.items()) if v.get("test_sets")}
    if not scored:
        return [
            *head,
            "Not evaluated yet: no store entry has leave-site-out results (`mtpgo evaluate --corpus`, "
            "`mtpgo reproduce --corpus`; the corpus and its test sets are in docs/corpus.md).",
            "",
        ]
    rows = [
        "| model | held-out recordings ADE | unseen sites ADE | gap (unseen / held-out) | out-of-range ADE |",
        "|---|---|---|---|---|",
    ]
    for mid, e in scored.items():
        sets = e["test_sets"]
        held = _ade(sets["heldout"]) if "heldout" in sets else float(e["metrics"]["ade"])
        unseen, ood = _ade(sets.get("unseen")), _ade(sets.get("ood"))
        gap = unseen / held if math.isfinite(unseen) and held > 0 else math.nan
        rows.append(f"| {mid} | {_fmt(held)} | {_fmt(unseen)} | {_fmt(gap)} | {_fmt(ood)} |")
    note = (
        "Held-out recordings: the corpus's `heldout` set for a model trained on the corpus, else the "
        "entry's own test split (other recordings of the sites it was trained on). A gap above 1 is "
        "the ADE lost on roads the model has never seen."
    )
    return [*head, note, "", *rows, ""]
