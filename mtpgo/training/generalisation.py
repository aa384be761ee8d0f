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

__all__ = [
    "TEST_SETS",
    "counted",
    "evaluate_test_sets",
    "generalisation_section",
    "generalisation_targets",
    "score_store",
    "test_set_metric",
]

log = logging.getLogger(__name__)

# corpus set -> what it measures (the corpus's non-training parts, see mtpgo.data.corpus)
TEST_SETS: Final[dict[str, str]] = {
    "heldout": "held-out recordings of the corpus's training sites",
    "unseen": "unseen sites drawn from the training ranges",
    "ood": "out-of-range sites",
}


def evaluate_test_sets(
    model: MTPGO,
    corpus: Path,
    heldout: bool = False,
    batch_size: int | None = None,
    known: dict[str, dict[str, Any]] | None = None,
) -> dict[str, dict[str, Any]]:
    """The metrics of ``model`` on the test split of every corpus test set that is built.

    Args:
        model: the model (its ``config.dataset`` picks the road type).
        corpus: the corpus folder of ``mtpgo data corpus``.
        heldout: also score the ``heldout`` set; only meaningful for a model trained on the corpus's
            ``train`` set (its sites are those).
        batch_size: scenes per forward pass (``EVAL_BATCH_SIZE`` when not given).
        known: blocks of sets the caller has scored already (taken as they are).

    Returns:
        ``{set: {"metrics", "metrics_target", "scenes"}}`` for the sets whose cache exists.

    Raises:
        ValueError: none of the wanted test sets is built for this data set.
    """
    from mtpgo.data.cache import load_split
    from mtpgo.data.corpus import corpus_cache
    from mtpgo.training.evaluate import EVAL_BATCH_SIZE, evaluate_model

    dataset = model.config.dataset
    out: dict[str, dict[str, Any]] = {}
    for name in TEST_SETS:
        cache = corpus_cache(corpus, name)
        if (name == "heldout" and not heldout) or not (cache / dataset / "test.pt").is_file():
            continue
        if known and name in known:  # already scored by the caller (the entry's own test split)
            out[name] = known[name]
            continue
        data = load_split(cache, dataset, "test", model.config.reads_context)
        metrics = evaluate_model(model, data, batch_size or EVAL_BATCH_SIZE)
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
    from mtpgo.training.store import entry_paths, read_entries, trained_on_corpus, update_sidecar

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
        sets = evaluate_test_sets(model, corpus, heldout=trained_on_corpus(sidecar))
        update_sidecar(store, model_id, {"test_sets": sets})
        log.info("%s: scored on %s", model_id, corpus)
        scored.append(model_id)
    return scored


def counted(n: int, noun: str, plural: str | None = None) -> str:
    """``"1 model"``, ``"3 models"`` (``plural``: the plural when it is not ``noun + "s"``)."""
    return f"{n} {noun if n == 1 else plural or noun + 's'}"


def _ade(block: dict[str, Any] | None) -> float:
    return math.nan if block is None else float(block["metrics"]["ade"])


def _fmt(value: float) -> str:
    return "—" if not math.isfinite(value) else f"{value:.2f}"


def test_set_metric(entry: dict[str, Any] | None, test_set: str, key: str) -> float:
    """Metric ``key`` (all agents) of a sidecar on one of its corpus test sets; NaN where not scored."""
    block = (entry or {}).get("test_sets", {}).get(test_set) if entry else None
    return math.nan if not block else float(block["metrics"][key])


def generalisation_targets(entries: dict[str, dict[str, Any]]) -> list[str]:
    """The corpus issue's targets per data set, as Markdown bullets (all agents, RK4 entries).

    1. on unseen sites every learned model beats CTRA on ADE, FDE and MR;
    2. on unseen sites the best learned ADE is at most a third of CV's;
    3. on out-of-range sites every learned model beats CV and CA on ADE, FDE and MR.
    """
    from mtpgo.models.motion import LEARNED_MOTION_MODELS

    lines = []
    for ds in sorted({mid.split("/")[0] for mid in entries}):
        learned = {m: entries.get(f"{ds}/{m}-rk4") for m in LEARNED_MOTION_MODELS}
        scored = {
            m: e for m, e in learned.items() if e is not None and "unseen" in (e.get("test_sets") or {})
        }
        base = {b: entries.get(f"{ds}/{b}-rk4") for b in ("cv", "ca", "ctra")}
        if not scored or any(math.isnan(test_set_metric(b, "unseen", "ade")) for b in base.values()):
            lines.append(
                f"- {ds}: not checkable yet (leave-site-out results of the baselines or models missing)"
            )
            continue
        missing = sorted(m for m in learned if m not in scored)
        unscored = f"{counted(len(missing), 'learned RK4 model')} not scored: {', '.join(missing)}"
        tail = f" ({unscored})" if missing else ""
        checks = (("unseen", ("ctra",)), ("ood", ("cv", "ca")))
        for test_set, against in checks:
            bad = [
                f"{m.upper()} {k.upper()} {test_set_metric(e, test_set, k):.2f} ≥ "
                f"{b.upper()} {test_set_metric(base[b], test_set, k):.2f}"
                for m, e in scored.items()
                for b in against
                for k in ("ade", "fde", "mr")
                if not test_set_metric(e, test_set, k) < test_set_metric(base[b], test_set, k)
            ]
            names = " and ".join(b.upper() for b in against)
            verdict = "met" if not bad else "NOT met: " + "; ".join(bad)
            lines.append(
                f"- {ds}, {TEST_SETS[test_set]}: every scored learned RK4 model beats {names} "
                f"on ADE, FDE, MR: {verdict}{tail}"
            )
        best = min(scored, key=lambda m: test_set_metric(scored[m], "unseen", "ade"))
        ade, cv = test_set_metric(scored[best], "unseen", "ade"), test_set_metric(base["cv"], "unseen", "ade")
        lines.append(
            f"- {ds}, unseen sites: best learned ADE {ade:.3f} ({best.upper()}) vs CV {cv:.3f} (ratio "
            f"{ade / cv:.3f}, target ≤ 0.333): {'met' if ade <= cv / 3.0 else 'NOT met'}"
        )
    return lines


def generalisation_section(entries: dict[str, dict[str, Any]]) -> list[str]:
    """The results' Markdown section on generalisation.

    Per store entry the ADE (all agents) on held-out recordings of its training sites, on unseen sites,
    their ratio (the generalisation gap) and on out-of-range sites.
    """
    from mtpgo.training.store import trained_on_corpus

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
        "| model | trained on | held-out recordings ADE | unseen sites ADE / FDE / MR "
        "| gap (unseen / held-out) | out-of-range ADE / FDE / MR |",
        "|---|---|---|---|---|---|",
    ]
    for mid, e in scored.items():
        sets = e["test_sets"]
        held = _ade(sets["heldout"]) if "heldout" in sets else float(e["metrics"]["ade"])
        unseen = _ade(sets.get("unseen"))
        gap = unseen / held if math.isfinite(unseen) and held > 0 else math.nan
        where = "corpus" if trained_on_corpus(e) else "standard (1 site)"
        if trained_on_corpus(e) and (e.get("training") or {}).get("init"):
            where = "corpus, fine-tuned"  # from an earlier checkpoint (training table: from what)
        triple = {
            s: " / ".join(_fmt(test_set_metric(e, s, k)) for k in ("ade", "fde", "mr"))
            for s in ("unseen", "ood")
        }
        rows.append(
            f"| {mid} | {where} | {_fmt(held)} | {triple['unseen']} | {_fmt(gap)} | {triple['ood']} |"
        )
    note = (
        "Held-out recordings: the corpus's `heldout` set for a model trained on the corpus, else the "
        "entry's own test split (other recordings of the sites it was trained on). A gap above 1 is "
        "the ADE lost on roads the model has never seen. Fine-tuned: trained on the corpus from the "
        "entry's earlier checkpoint (the training table says what that had been trained on)."
    )
    return [*head, note, "", *generalisation_targets(entries), "", *rows, ""]
