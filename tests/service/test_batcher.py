"""The dynamic batcher on its own: merging, agent limit, cancellation, stop."""

from __future__ import annotations

import asyncio
import threading
import time

import pytest

from mtpgo.service.batcher import Batcher, BatchResult
from mtpgo.service.errors import ModelUnavailable
from mtpgo.service.metrics import ServiceMetrics


class Recorder:
    """``scenes -> 10 * scene``, recording the scenes of each batch; optionally blocks on a gate.

    ``entered`` is set once a batch has left the queue and reached the runner.
    """

    def __init__(self, gate: threading.Event | None = None) -> None:
        self.batches: list[list[int]] = []
        self.gate = gate
        self.entered = threading.Event()

    def __call__(self, scenes: list[int]) -> list[int]:
        self.entered.set()
        if self.gate is not None:
            self.gate.wait(5.0)
        self.batches.append(list(scenes))
        return [10 * s for s in scenes]


async def _held(run: Recorder) -> None:
    """Wait until the runner thread holds its first batch at the gate."""
    assert await asyncio.to_thread(run.entered.wait, 5.0), "the first batch never reached the runner"


async def _queued(batcher: Batcher[int, int], depth: int) -> None:
    """Let the submitted tasks run up to their first await (where they have queued), then check it."""
    await asyncio.sleep(0)  # one loop turn, not a delay: every ready task steps once
    assert batcher.depth == depth


def _batcher(run: Recorder, **kw: float) -> Batcher[int, int]:
    options = {"max_agents": 100, "max_delay_s": 0.05, "queue_size": 100} | kw
    return Batcher(
        "m",
        run,
        max_agents=int(options["max_agents"]),
        max_delay_s=options["max_delay_s"],
        queue_size=int(options["queue_size"]),
        metrics=ServiceMetrics(),
    )


async def _submit_all(
    batcher: Batcher[int, int], items: list[tuple[list[int], int]]
) -> list[BatchResult[int]]:
    deadline = time.perf_counter() + 10
    return list(await asyncio.gather(*(batcher.submit(s, a, deadline) for s, a in items)))


def test_concurrent_items_merge_into_one_batch() -> None:
    run = Recorder()
    batcher = _batcher(run)
    batcher.start()
    try:
        results = asyncio.run(_submit_all(batcher, [([k], 2) for k in range(5)]))
    finally:
        batcher.stop()
    assert run.batches == [[0, 1, 2, 3, 4]]
    assert [r.outputs for r in results] == [[0], [10], [20], [30], [40]]
    assert all(r.batch_agents == 10 and r.batch_scenes == 5 for r in results)


def test_agent_limit_splits_batches_in_arrival_order() -> None:
    gate = threading.Event()
    run = Recorder(gate)
    batcher = _batcher(run, max_agents=4, max_delay_s=0.0)
    batcher.start()

    async def main() -> list[BatchResult[int]]:
        first = asyncio.ensure_future(batcher.submit([0], 1, time.perf_counter() + 10))
        await _held(run)  # the thread holds item 0 at the gate; the rest queue up
        rest = asyncio.gather(
            *(batcher.submit([k], a, time.perf_counter() + 10) for k, a in [(1, 2), (2, 2), (3, 9), (4, 1)])
        )
        await _queued(batcher, 4)
        gate.set()
        return [await first, *await rest]

    try:
        results = asyncio.run(main())
    finally:
        batcher.stop()
    assert run.batches == [[0], [1, 2], [3], [4]]  # 2 + 2 = 4 fit; 9 runs alone (over the limit)
    assert [r.outputs[0] for r in results] == [0, 10, 20, 30, 40]


def test_cancelled_item_is_not_computed() -> None:
    gate = threading.Event()
    run = Recorder(gate)
    batcher = _batcher(run, max_delay_s=0.0)
    batcher.start()

    async def main() -> None:
        first = asyncio.ensure_future(batcher.submit([0], 1, time.perf_counter() + 10))
        await _held(run)
        gone = asyncio.ensure_future(batcher.submit([1], 1, time.perf_counter() + 10))
        await _queued(batcher, 1)
        gone.cancel()  # the client left while queued
        with pytest.raises(asyncio.CancelledError):
            await gone  # its work item's future is cancelled with it
        gate.set()
        await first
        assert (await batcher.submit([2], 1, time.perf_counter() + 10)).outputs == [20]

    try:
        asyncio.run(main())
    finally:
        batcher.stop()
    assert run.batches == [[0], [2]]


def test_stop_fails_waiting_items_and_refuses_new_ones() -> None:
    gate = threading.Event()
    run = Recorder(gate)
    batcher = _batcher(run, max_delay_s=0.0)
    batcher.start()

    async def main() -> None:
        running = asyncio.ensure_future(batcher.submit([0], 1, time.perf_counter() + 10))
        await _held(run)
        waiting = asyncio.ensure_future(batcher.submit([1], 1, time.perf_counter() + 10))
        await _queued(batcher, 1)
        stopping = asyncio.ensure_future(asyncio.to_thread(batcher.stop))
        with pytest.raises(ModelUnavailable):
            await waiting  # failed by stop() while item 0 still runs
        assert not running.done() and not stopping.done()  # stop() waits for the running batch
        gate.set()
        await stopping
        assert (await running).outputs == [0]
        with pytest.raises(ModelUnavailable):
            await batcher.submit([2], 1, time.perf_counter() + 10)

    asyncio.run(main())
