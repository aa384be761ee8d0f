"""The generalisation-gap table of docs/results.md and its inputs."""

from __future__ import annotations

from typing import Any

import pytest

from mtpgo.training.generalisation import generalisation_section


def _block(ade: float, fde: float | None = None, mr: float = 0.5) -> dict[str, Any]:
    metrics = {"ade": ade, "fde": 3 * ade if fde is None else fde, "mr": mr}
    return {"metrics": metrics, "metrics_target": metrics, "scenes": 10}


def test_gap_table_uses_the_heldout_set_or_the_entrys_own_test_split() -> None:
    entries = {
        # trained on the standard data: held-out recordings = its own test split
        "round/2xi-rk4": {"metrics": {"ade": 0.8}, "test_sets": {"unseen": _block(2.0), "ood": _block(3.0)}},
        # trained on the corpus: the corpus's heldout set
        "round/st-rk4": {
            "metrics": {"ade": 9.9},
            "test_sets": {"heldout": _block(1.0), "unseen": _block(1.5)},
        },
        "round/uc-rk4": {"metrics": {"ade": 1.0}},  # not scored on the corpus: no row
        # fine-tuned on the corpus from an earlier checkpoint
        "round/ct-rk4": {
            "metrics": {"ade": 1.2},
            "test_sets": {"heldout": _block(1.0), "unseen": _block(1.2)},
            "training": {"data": {"source": "corpus"}, "init": {"model_id": "round/ct-rk4"}},
        },
    }
    lines = generalisation_section(entries)
    assert (
        "| round/2xi-rk4 | standard (1 site) | 0.80 | 2.00 / 6.00 / 0.50 | 2.50 | 3.00 / 9.00 / 0.50 |"
        in lines
    )
    assert "| round/st-rk4 | standard (1 site) | 1.00 | 1.50 / 4.50 / 0.50 | 1.50 | — / — / — |" in lines
    assert not any("uc-rk4" in line for line in lines)
    assert "| round/ct-rk4 | corpus, fine-tuned | 1.00 | 1.20 / 3.60 / 0.50 | 1.20 | — / — / — |" in lines


def _scored(_motion: str, unseen: float, ood: float, mr: float = 0.5) -> dict[str, Any]:
    return {
        "dataset": "round",
        "metrics": {"ade": unseen},
        "test_sets": {"unseen": _block(unseen, mr=mr), "ood": _block(ood, mr=mr)},
    }


def test_leave_site_out_targets_pass_and_fail_with_numbers() -> None:
    from mtpgo.models.motion import LEARNED_MOTION_MODELS
    from mtpgo.training.generalisation import generalisation_targets

    entries = {
        "round/cv-rk4": _scored("cv", 3.0, 4.0, 0.9),
        "round/ca-rk4": _scored("ca", 3.5, 4.5, 0.9),
        "round/ctra-rk4": _scored("ctra", 2.0, 3.0, 0.8),
        "round/2xi-rk4": _scored("2xi", 0.9, 2.0, 0.4),
        "round/st-rk4": _scored("st", 2.5, 3.9, 0.6),  # loses to CTRA on unseen sites
    }
    lines = generalisation_targets(entries)
    assert lines[0].startswith("- round, unseen sites drawn from the training ranges: every scored")
    assert "NOT met: ST ADE 2.50 ≥ CTRA 2.00; ST FDE 7.50 ≥ CTRA 6.00" in lines[0]
    assert f"({len(LEARNED_MOTION_MODELS) - 2} learned RK4 models not scored" in lines[0]
    assert "beats CV and CA on ADE, FDE, MR: met" in lines[1]  # out-of-range: both beat CV and CA
    assert "best learned ADE 0.900 (2XI) vs CV 3.000 (ratio 0.300, target ≤ 0.333): met" in lines[2]
    assert generalisation_targets({"round/2xi-rk4": _scored("2xi", 1.0, 1.0)})[0].endswith("missing)")


def test_gap_table_says_when_nothing_was_scored() -> None:
    lines = generalisation_section({"round/2xi-rk4": {"metrics": {"ade": 0.8}}})
    assert lines[0] == "## Generalisation to unseen sites"
    assert any(line.startswith("Not evaluated yet") for line in lines)


def test_evaluate_test_sets_needs_a_built_corpus(tmp_path: Any) -> None:
    from mtpgo.models.build import build_model
    from mtpgo.training.generalisation import evaluate_test_sets

    model = build_model({"motion": "cv"})
    with pytest.raises(ValueError, match="no corpus test set of round is built; run `mtpgo data corpus`"):
        evaluate_test_sets(model, tmp_path)
