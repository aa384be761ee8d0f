"""The service runs the library's kernels eagerly unless ``Settings.compile`` (``MTPGO_COMPILE``) asks."""

from __future__ import annotations

from pathlib import Path

import pytest

from mtpgo.models.compiled import COMPILE_ENV, compile_enabled
from mtpgo.service.app import create_app
from mtpgo.service.settings import Settings


@pytest.mark.parametrize("wanted", [False, True])
def test_create_app_sets_the_library_switch(
    wanted: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(COMPILE_ENV, "0" if wanted else "1")  # the opposite, so the app must set it
    create_app(Settings(model_store=tmp_path, compile=wanted))
    assert compile_enabled() is wanted


def test_compile_is_off_by_default_and_read_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(COMPILE_ENV, raising=False)
    assert Settings().compile is False
    monkeypatch.setenv(COMPILE_ENV, "1")
    assert Settings().compile is True
