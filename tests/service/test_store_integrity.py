"""Model integrity (issue 17, item 6 and 7): what the store loader refuses, and what it never exposes."""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

import pytest
import torch
from _store import write_store

from mtpgo.metadata import strip_absolute_paths
from mtpgo.models.build import build_model, load_checkpoint, save_checkpoint
from mtpgo.service.metrics import ServiceMetrics
from mtpgo.service.onnx_backend import cached_path
from mtpgo.service.registry import ModelRegistry
from mtpgo.service.settings import Settings
from mtpgo.service.store import cache_dir, file_sha256, load_store
from mtpgo.training.store import scrub_checkpoints, scrub_sidecars, write_entry

SHIPPED = Path(__file__).resolve().parents[2] / "models" / "store"


def _load(store: Path, **overrides: object) -> ModelRegistry:
    settings = Settings(model_store=store, backend="torch", export_workers=1, **overrides)  # type: ignore[arg-type]
    registry = ModelRegistry(settings)
    load_store(registry, settings, ServiceMetrics())
    return registry


def _reasons(registry: ModelRegistry) -> dict[str, str]:
    return {s.checkpoint: s.reason for s in registry.skipped}


def _entry(store: Path, model_id: str, seed: int = 0, ade: float = 1.0) -> Path:
    """A store entry (checkpoint + sidecar) the way training writes it."""
    dataset, rest = model_id.split("/")
    motion, solver = rest.rsplit("-", 1)
    torch.manual_seed(seed)
    model = build_model(
        {"dataset": dataset, "motion": motion, "solver": solver, "hidden": 16, "components": 3}
    )
    meta = {"metrics": {"ade": ade}, "training": {"data": "/home/someone/secret/standard/cache"}}
    pt, _ = write_entry(store, model, meta)
    return pt


def test_sidecar_hash_is_verified(tmp_path: Path) -> None:
    pt = _entry(tmp_path, "round/ct-rk4")
    side = pt.with_suffix(".json")
    content = json.loads(side.read_text())
    content["sha256"] = "0" * 64
    side.write_text(json.dumps(content))
    registry = _load(tmp_path)
    assert not registry.models and "does not match its sidecar" in _reasons(registry)["round/ct-rk4.pt"]


def test_id_must_match_the_place_in_the_store(tmp_path: Path) -> None:
    real = _entry(tmp_path, "round/2xi-rk4", seed=0)
    shadow = tmp_path / "round" / "0-shadow.pt"
    shadow.write_bytes(real.read_bytes())  # embedded id round/2xi-rk4, sorted before the real file
    registry = _load(tmp_path)
    assert registry.models["round/2xi-rk4"].info.checkpoint == "round/2xi-rk4.pt"
    assert "its place in the store is round/0-shadow" in _reasons(registry)["round/0-shadow.pt"]


def test_duplicate_id_outside_dataset_folders_is_refused(tmp_path: Path) -> None:
    _entry(tmp_path, "round/2xi-rk4")
    (tmp_path / "stray.pt").write_bytes((tmp_path / "round" / "2xi-rk4.pt").read_bytes())
    registry = _load(tmp_path)
    assert registry.models["round/2xi-rk4"].info.checkpoint == "round/2xi-rk4.pt"
    assert "already loaded" in _reasons(registry)["stray.pt"]


def test_symlink_out_of_the_store_is_refused(tmp_path: Path) -> None:
    store, outside = tmp_path / "store", tmp_path / "outside"
    paths = write_store(outside, ["round/ct-heun"])
    store.mkdir()
    (store / "linked.pt").symlink_to(paths["round/ct-heun"])
    registry = _load(store)
    assert not registry.models and "outside the model store" in _reasons(registry)["linked.pt"]


def test_fifo_does_not_block_start_up(tmp_path: Path) -> None:
    write_store(tmp_path, ["round/ct-heun"])
    os.mkfifo(tmp_path / "pipe.pt")
    done: list[ModelRegistry] = []
    thread = threading.Thread(target=lambda: done.append(_load(tmp_path)), daemon=True)
    thread.start()
    thread.join(120)
    assert done, "loading the store blocked on a FIFO"
    assert "not a regular file" in _reasons(done[0])["pipe.pt"]
    assert list(done[0].models) == ["round/ct-heun"]


def test_default_comes_from_verified_sidecar_metrics_not_checkpoint_claims(tmp_path: Path) -> None:
    _entry(tmp_path, "round/ct-rk4", seed=0, ade=2.0)
    _entry(tmp_path, "round/cl-rk4", seed=1, ade=1.0)
    # a sidecar-less checkpoint whose own metadata claims a test ADE of 1e-6
    torch.manual_seed(2)
    liar = build_model({"dataset": "round", "motion": "ca", "solver": "rk4", "hidden": 16, "components": 3})
    save_checkpoint(tmp_path / "liar.pt", liar, {"metrics": {"ade": 1e-6}})
    registry = _load(tmp_path)
    assert set(registry.models) == {"round/ct-rk4", "round/cl-rk4", "round/ca-rk4"}
    assert registry.default_id("roundabout") == "round/cl-rk4"


def test_nan_weights_are_skipped_and_reported(tmp_path: Path) -> None:
    paths = write_store(tmp_path, ["round/ct-heun", "highd/2xi-rk4"])
    model, meta = load_checkpoint(paths["round/ct-heun"])
    with torch.no_grad():
        for p in model.parameters():
            p.fill_(float("nan"))
    save_checkpoint(paths["round/ct-heun"], model, meta)
    registry = _load(tmp_path)
    assert "not finite" in _reasons(registry)["round-ct-heun.pt"]
    health = registry.health()
    assert not health.ready and health.roads["roundabout"] is None
    assert [s.checkpoint for s in health.skipped_checkpoints] == ["round-ct-heun.pt"]


def test_served_metadata_and_reasons_hold_no_absolute_path(tmp_path: Path) -> None:
    _entry(tmp_path, "round/ct-rk4")
    (tmp_path / "broken.pt").write_bytes(b"not a checkpoint")
    registry = _load(tmp_path)
    text = registry.listing().model_dump_json() + registry.health().model_dump_json()
    assert str(tmp_path) not in text and "/home/someone" not in text
    assert registry.models["round/ct-rk4"].info.training["data"] == "standard/cache"


def test_read_only_store_caches_in_a_private_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("mtpgo.service.store.os.access", lambda _path, _mode: False)  # as if read-only
    folder = cache_dir(Settings(model_store=tmp_path / "ro"))
    assert folder.is_dir() and (folder.stat().st_mode & 0o077) == 0
    assert folder.name.startswith("mtpgo-onnx-") and folder.name != "mtpgo-onnx-cache"


def test_swapped_onnx_graph_is_detected(tmp_path: Path) -> None:
    """A cached graph of another model under this checkpoint's name is discarded and re-exported."""
    paths = write_store(tmp_path / "store", ["round/cv-rk4", "round/ct-heun"], horizon=3)
    settings = Settings(model_store=tmp_path / "store", cache_dir=tmp_path / "cache", export_workers=1)
    first = ModelRegistry(settings)
    load_store(first, settings, ServiceMetrics())
    assert {m.info.backend for m in first.models.values()} == {"onnx"}
    graphs = {m: cached_path(file_sha256(p), tmp_path / "cache") for m, p in paths.items()}
    swapped = graphs["round/ct-heun"].read_bytes()
    graphs["round/cv-rk4"].write_bytes(swapped)
    graphs["round/cv-rk4"].with_suffix(".ort-opt.onnx").unlink(missing_ok=True)
    again = ModelRegistry(settings)
    load_store(again, settings, ServiceMetrics())
    assert again.models["round/cv-rk4"].info.backend == "onnx"
    assert graphs["round/cv-rk4"].read_bytes() != swapped  # re-exported from the checkpoint


def _absolute_strings(value: object) -> list[str]:
    """Every string in plain data that is, or contains, an absolute path."""
    if isinstance(value, str):
        return [value] if strip_absolute_paths(value) != value else []
    if isinstance(value, dict):
        return [s for v in value.values() for s in _absolute_strings(v)]
    if isinstance(value, list):
        return [s for v in value for s in _absolute_strings(v)]
    return []


def test_shipped_store_holds_no_absolute_path_and_sidecars_match_their_checkpoints() -> None:
    sidecars = sorted(SHIPPED.glob("*/*.json"))
    assert sidecars
    for side in sidecars:
        content = json.loads(side.read_text())
        assert not _absolute_strings(content), side.name
        assert content["sha256"] == file_sha256(side.with_suffix(".pt")), side.name
        _, meta = load_checkpoint(side.with_suffix(".pt"))
        assert not _absolute_strings(meta), side.with_suffix(".pt").name


def test_scrub_sidecars_strips_paths_and_keeps_the_checkpoint(tmp_path: Path) -> None:
    pt = _entry(tmp_path, "round/ct-rk4")
    side = pt.with_suffix(".json")
    content = json.loads(side.read_text())
    assert content["training"]["data"] == "standard/cache"  # the writer stores none
    content["evaluation"] = {"cache": str(tmp_path / "frozen/data_cache/standard/cache")}  # an old one
    side.write_text(json.dumps(content))
    before = pt.read_bytes()
    assert scrub_sidecars(tmp_path) == [side]
    assert json.loads(side.read_text())["evaluation"] == {"cache": "standard/cache"}
    assert pt.read_bytes() == before and scrub_sidecars(tmp_path) == []
    assert list(_load(tmp_path).models) == ["round/ct-rk4"]  # the sha256 still matches


def test_scrub_checkpoints_strips_meta_paths_keeps_weights_and_the_hash(tmp_path: Path) -> None:
    pt = _entry(tmp_path, "round/ct-rk4")
    model, meta = load_checkpoint(pt)
    old = {"data": str(tmp_path / "frozen/data_cache/standard/cache")}  # the training machine's path
    save_checkpoint(pt, model, {**meta, "train_config": old})
    assert scrub_checkpoints(tmp_path) == [pt]
    clean, clean_meta = load_checkpoint(pt)
    assert clean_meta["train_config"] == {"data": "standard/cache"}
    for key, value in model.state_dict().items():
        assert torch.equal(clean.state_dict()[key], value), key
    assert json.loads(pt.with_suffix(".json").read_text())["sha256"] == file_sha256(pt)
    assert scrub_checkpoints(tmp_path) == []
    assert list(_load(tmp_path).models) == ["round/ct-rk4"]  # the new sha256 matches
