"""docs/service.md's settings table is the one generated from :class:`Settings`."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import Field

from mtpgo.service.settings import Settings
from mtpgo.service.settings_doc import BEGIN, DOC, END, main, render, settings_table


class _Extended(Settings):
    new_knob: int = Field(default=3, description="A knob | with a pipe.")


class _Undocumented(Settings):
    silent: int = 0


def test_service_doc_table_is_generated_from_settings() -> None:
    text = DOC.read_text()
    assert render(text) == text, "docs/service.md's settings table is stale: run `make docs`"


def test_table_has_one_row_per_setting_with_env_name_and_repo_relative_default() -> None:
    rows = settings_table().splitlines()[2:]
    assert len(rows) == len(Settings.model_fields)
    assert rows[0] == (
        f"| `MTPGO_MODEL_STORE` | `models/store` | {Settings.model_fields['model_store'].description} |"
    )
    assert all(row.startswith("| `MTPGO_") for row in rows)


def test_a_new_setting_changes_the_table() -> None:
    table = settings_table(_Extended)
    assert table.splitlines()[-1] == "| `MTPGO_NEW_KNOB` | `3` | A knob \\| with a pipe. |"
    text = DOC.read_text()
    assert render(text, _Extended) != text


def test_a_setting_without_description_is_refused() -> None:
    with pytest.raises(ValueError, match=r"'silent'.*no description"):
        settings_table(_Undocumented)


def test_render_needs_both_markers() -> None:
    with pytest.raises(ValueError, match="no settings table block"):
        render(f"{END}\n{BEGIN}\n")


def test_cli_checks_and_rewrites(tmp_path: Path) -> None:
    doc = tmp_path / "service.md"
    doc.write_text(f"# Service\n\n{BEGIN}\n| stale |\n{END}\n\nafter\n")
    assert main(["--doc", str(doc), "--check"]) == 1
    assert main(["--doc", str(doc)]) == 0
    assert doc.read_text() == f"# Service\n\n{BEGIN}\n{settings_table()}{END}\n\nafter\n"
    assert main(["--doc", str(doc), "--check"]) == 0
