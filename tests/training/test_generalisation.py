"""The generalisation-gap table of docs/results.md and its inputs."""

from __future__ import annotations

from typing import Any

import pytest

from mtpgo.training.generalisation import generalisation_section


def _block(ade: float) -> dict[str, Any]:
    return {"metrics": {"ade": ade}, "metrics_target": {"ade": ade}, "scenes": 10}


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
    }
    lines = generalisation_section(entries)
    assert "| round/2xi-rk4 | 0.80 | 2.00 | 2.50 | 3.00 |" in lines
    assert "| round/st-rk4 | 1.00 | 1.50 | 1.50 | — |" in lines
    assert not any("uc-rk4" in line for line in lines)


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
