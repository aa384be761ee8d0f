"""Bounded work (issue 17, items 1 and 2): adaptive solver budgets, chunked large items, cancelled work."""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path

import pytest
import torch
from _store import write_store

from mtpgo.models.build import load_checkpoint
from mtpgo.models.solvers import SolverBudgetExceeded, evaluation_budget, get_solver
from mtpgo.service.batcher import Batcher
from mtpgo.service.errors import DeadlineExceeded, SolverGaveUp
from mtpgo.service.metrics import ServiceMetrics
from mtpgo.service.prepare import prepare_scene
from mtpgo.service.schemas import SceneInput
from mtpgo.service.torch_backend import TorchRunner
from mtpgo.service.wire_examples import EXAMPLE_REQUEST


def _stiff(x: torch.Tensor) -> torch.Tensor:
    return -1e7 * (x - torch.sin(1e5 * x))  # drives dopri5's step toward zero


def test_budget_stops_an_adaptive_solve() -> None:
    solver = get_solver("dopri5")
    x = torch.ones(4, 3)
    with evaluation_budget(200), pytest.raises(SolverBudgetExceeded, match="200 function evaluations"):
        solver.step(_stiff, x, 0.2)
    assert torch.isfinite(solver.step(lambda s: -s, x, 0.2)).all()  # outside the block: no budget


def test_budget_deadline_stops_an_adaptive_solve() -> None:
    with evaluation_budget(10**9, deadline=time.perf_counter()), pytest.raises(SolverBudgetExceeded):
        get_solver("adams").step(_stiff, torch.ones(2, 3), 0.2)


@pytest.mark.parametrize("model_id", ["round/st-dopri5", "round/2xi-adams"])
def test_real_rollout_fits_the_budget_and_a_tiny_one_gives_up(tmp_path: Path, model_id: str) -> None:
    path = write_store(tmp_path, [model_id])[model_id]
    model, _ = load_checkpoint(path)
    scene = prepare_scene(
        SceneInput.model_validate(EXAMPLE_REQUEST["scenes"][0]), 0, "round", model.config.num_history
    )
    runner = TorchRunner(model)
    with evaluation_budget(20_000):  # the service default
        (out,) = runner([scene])
    assert out.mean.shape[0] == scene.agents
    with evaluation_budget(5), pytest.raises(SolverBudgetExceeded):
        runner([scene])


class Scripted:
    """``scenes -> 10 * scene``; scene 666 makes the solver give up; records each call."""

    def __init__(self) -> None:
        self.calls: list[list[int]] = []
        self.gate = threading.Event()
        self.gate.set()
        self.entered = threading.Event()  # set when a batch reaches the runner

    def __call__(self, scenes: list[int]) -> list[int]:
        self.entered.set()
        self.gate.wait(5)
        self.calls.append(list(scenes))
        if 666 in scenes:
            raise SolverBudgetExceeded("adaptive solver needed more than 5 function evaluations")
        return [10 * s for s in scenes]


async def _held(run: Scripted) -> None:
    """Wait until the runner thread holds its first batch at the gate."""
    assert await asyncio.to_thread(run.entered.wait, 5.0), "the first batch never reached the runner"


async def _queued(batcher: Batcher[int, int], depth: int) -> None:
    """Let the submitted tasks run up to their first await (where they have queued), then check it."""
    await asyncio.sleep(0)  # one loop turn, not a delay: every ready task steps once
    assert batcher.depth == depth


def _batcher(run: Scripted, max_agents: int = 10) -> Batcher[int, int]:
    return Batcher(
        "m",
        run,
        max_agents=max_agents,
        max_delay_s=0.0,
        queue_size=100,
        metrics=ServiceMetrics(),
        scene_agents=lambda _s: 4,
        release_agents=8,
    )


def test_solver_giving_up_fails_only_its_item_and_the_thread_goes_on() -> None:
    run = Scripted()
    batcher = _batcher(run)
    batcher.start()

    async def main() -> list[object]:
        run.gate.clear()
        first = asyncio.ensure_future(batcher.submit([0], 1, time.perf_counter() + 10))
        await _held(run)
        deadline = time.perf_counter() + 10
        rest = [asyncio.ensure_future(batcher.submit([s], 1, deadline)) for s in (1, 666, 2)]
        await _queued(batcher, 3)
        run.gate.set()
        out = await asyncio.gather(first, *rest, return_exceptions=True)
        later = await batcher.submit([3], 1, time.perf_counter() + 10)
        return [*out, later]

    try:
        first, one, bad, two, later = asyncio.run(main())
    finally:
        batcher.stop()
    assert isinstance(bad, SolverGaveUp) and "could not predict" in bad.message
    assert [r.outputs for r in (first, one, two, later)] == [[0], [10], [20], [30]]  # type: ignore[attr-defined]


def test_large_item_runs_in_bounded_chunks() -> None:
    run = Scripted()
    batcher = _batcher(run, max_agents=10)  # 4 agents per scene: 2 scenes per chunk
    batcher.start()
    try:
        result = asyncio.run(batcher.submit([1, 2, 3, 4, 5], 20, time.perf_counter() + 10))
    finally:
        batcher.stop()
    assert run.calls == [[1, 2], [3, 4], [5]]
    assert result.outputs == [10, 20, 30, 40, 50]


def test_deadline_is_checked_between_chunks() -> None:
    run = Scripted()
    slow = Scripted()

    def sleepy(scenes: list[int]) -> list[int]:
        time.sleep(0.3)
        return slow(scenes)

    batcher = Batcher(
        "m",
        sleepy,
        max_agents=4,
        max_delay_s=0.0,
        queue_size=10,
        metrics=ServiceMetrics(),
        scene_agents=lambda _s: 4,
    )
    batcher.start()
    try:
        with pytest.raises(DeadlineExceeded):
            asyncio.run(batcher.submit(list(range(10)), 40, time.perf_counter() + 0.45))
    finally:
        batcher.stop()  # joins the thread: the chunk that was running has ended
    assert len(slow.calls) <= 3 < 10  # stopped at the deadline, not after all ten chunks
    assert not run.calls


def test_cancelled_items_are_dropped_before_batching() -> None:
    run = Scripted()
    batcher = _batcher(run, max_agents=3)
    batcher.start()

    async def main() -> None:
        run.gate.clear()
        first = asyncio.ensure_future(batcher.submit([0], 1, time.perf_counter() + 10))
        await _held(run)
        gone = [asyncio.ensure_future(batcher.submit([k], 1, time.perf_counter() + 10)) for k in (1, 2, 3)]
        kept = asyncio.ensure_future(batcher.submit([4], 1, time.perf_counter() + 10))
        await _queued(batcher, 4)
        for task in gone:
            task.cancel()
        cancelled = await asyncio.gather(*gone, return_exceptions=True)  # the cancellations have landed
        assert all(isinstance(c, asyncio.CancelledError) for c in cancelled)
        run.gate.set()
        await first
        assert (await kept).outputs == [40]

    try:
        asyncio.run(main())
    finally:
        batcher.stop()
    assert run.calls == [[0], [4]]  # the gone items neither ran nor took the batch's room
