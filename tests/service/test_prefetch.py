"""Parallel ONNX export at start-up: worker processes fill the cache the loader then reads."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
from _store import write_store

from mtpgo.service.metrics import ServiceMetrics
from mtpgo.service.onnx_backend import cached_path
from mtpgo.service.prefetch import prefetch_exports
from mtpgo.service.registry import ModelRegistry
from mtpgo.service.settings import Settings
from mtpgo.service.store import file_sha256, load_store


def test_workers_export_missing_graphs_once_and_the_store_loads_from_them(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    store, cache = tmp_path / "store", tmp_path / "cache"
    paths = write_store(store, ["round/2xi-heun", "highd/st-rk4", "round/2xi-dopri5"], horizon=3)
    (store / "broken.pt").write_bytes(b"not a checkpoint")
    jobs = [(p, file_sha256(p)) for p in sorted(store.glob("*.pt"))]

    with caplog.at_level(logging.WARNING, logger="mtpgo.service.prefetch"):
        assert prefetch_exports(jobs, cache, workers=2) == 2  # dopri5 never exports; broken is logged
    assert "broken.pt" in caplog.text
    for model_id in ("round/2xi-heun", "highd/st-rk4"):
        assert cached_path(file_sha256(paths[model_id]), cache).is_file()
    assert not cached_path(file_sha256(paths["round/2xi-dopri5"]), cache).exists()
    assert prefetch_exports(jobs, cache, workers=2) == 0  # everything cached: no pool at all

    settings = Settings(model_store=store, cache_dir=cache, export_workers=2)
    registry = ModelRegistry(settings)
    load_store(registry, settings, ServiceMetrics())
    backends = {model_id: m.info.backend for model_id, m in registry.models.items()}
    assert backends == {"round/2xi-heun": "onnx", "highd/st-rk4": "onnx", "round/2xi-dopri5": "torch"}
    assert [s.checkpoint for s in registry.skipped] == ["broken.pt"]
