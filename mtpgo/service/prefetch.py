"""Export the store's missing ONNX graphs in parallel worker processes before the models load.

Exporting a full 25-step rollout takes 10-60 s of one core per checkpoint, and a store holds dozens, so
a first start would spend minutes exporting one graph after another. :func:`prefetch_exports` runs those
exports in a pool of fresh (spawned) processes, one torch thread each, writing into the same cache that
:func:`mtpgo.service.onnx_backend.cached_export` reads; the service process then finds every graph
cached. A checkpoint that fails here is left alone: the normal load path tries again and records why it
failed (or falls back to torch), so prefetching can only save time, never change what serves.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

__all__ = ["export_one", "prefetch_exports"]

log = logging.getLogger(__name__)


def export_one(checkpoint: str, sha256: str, cache: str) -> str | None:
    """In a worker: export one checkpoint's graph into ``cache`` unless cached or not exportable.

    Returns:
        The model id when a graph was exported, ``None`` when nothing needed doing.
    """
    import torch

    from mtpgo.models.build import load_checkpoint
    from mtpgo.service.onnx_backend import cached_export, cached_path, exportable

    torch.set_num_threads(1)
    try:
        model, _ = load_checkpoint(Path(checkpoint))
        if not exportable(model) or cached_path(sha256, Path(cache)).is_file():
            return None
        cached_export(model, sha256, Path(cache))
    except Exception as exc:
        # a plain RuntimeError: an exception class that does not unpickle would break the whole pool
        raise RuntimeError(f"{type(exc).__name__}: {exc}") from None
    return model.config.model_id


def prefetch_exports(jobs: list[tuple[Path, str]], cache: Path, workers: int) -> int:
    """Export the graphs of ``jobs`` (checkpoint path, its SHA-256) that ``cache`` lacks, ``workers`` at once.

    Args:
        jobs: every checkpoint of the store with its hash.
        cache: the ONNX cache directory.
        workers: processes (0: one per CPU core available to this process); at most one per job.

    Returns:
        How many graphs were exported.
    """
    from mtpgo.service.onnx_backend import cached_path

    todo = [(p, sha) for p, sha in jobs if not cached_path(sha, cache).is_file()]
    if not todo:
        return 0
    workers = workers or len(os.sched_getaffinity(0))
    workers = min(workers, len(todo))
    if workers <= 1:
        return 0  # the service process exports them itself while loading
    cache.mkdir(parents=True, exist_ok=True)
    start, done = time.perf_counter(), 0
    log.info("exporting up to %d ONNX graphs in %d processes", len(todo), workers)
    context = multiprocessing.get_context("spawn")  # fresh interpreters: no forked torch/OpenMP state
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = {pool.submit(export_one, str(p), sha, str(cache)): p for p, sha in todo}
        for future in as_completed(futures):
            try:
                done += future.result() is not None
            except Exception as exc:  # the load path retries and records the reason
                log.warning("parallel export of %s failed (%s: %s)", futures[future], type(exc).__name__, exc)
    log.info("exported %d ONNX graphs in %.1f s", done, time.perf_counter() - start)
    return done
