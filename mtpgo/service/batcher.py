"""Dynamic batching: one inference thread per model merges concurrent requests into one graph batch.

Requests enter a bounded queue as :class:`WorkItem` s (the scenes of one request for one model) and wait
on an asyncio future. The model's thread takes the oldest item, waits up to ``max_delay_s`` after that
item's arrival for more, and runs every item that fits in ``max_agents`` as one call of ``run``
(greedy, in arrival order). An item larger than the limit runs alone, cut into chunks of whole scenes
of at most ``max_agents`` agents, its deadline checked between chunks. Items whose client is gone
(future cancelled) are dropped when taken from the queue; those past their deadline get
:class:`~mtpgo.service.errors.DeadlineExceeded`. Each call of ``run`` happens inside ``guard(deadline)``
(the runner's wall-clock and solver budget, :func:`mtpgo.models.solvers.evaluation_budget`). An
exception in ``run`` fails only that batch's items (:class:`~mtpgo.service.errors.InferenceFailed`); a
solver that gives up in a batch of several items is retried item by item, so only the items that make
it give up fail (:class:`~mtpgo.service.errors.SolverGaveUp`). The thread then goes on with the next
batch; after a batch of ``release_agents`` agents or more it returns freed memory to the system.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from mtpgo.models.solvers import SolverBudgetExceeded
from mtpgo.service.errors import (
    DeadlineExceeded,
    InferenceFailed,
    ModelUnavailable,
    QueueFull,
    ServiceError,
    SolverGaveUp,
)
from mtpgo.service.memory import release_memory
from mtpgo.service.metrics import ServiceMetrics

__all__ = ["BatchResult", "Batcher", "WorkItem"]

log = logging.getLogger(__name__)
In = TypeVar("In")
Out = TypeVar("Out")


@dataclass(frozen=True)
class BatchResult(Generic[Out]):
    """What one work item gets back: its outputs (one per scene) and where the time went."""

    outputs: list[Out]
    queue_s: float
    inference_s: float
    batch_agents: int
    batch_scenes: int


@dataclass(eq=False)
class WorkItem(Generic[In, Out]):
    """The scenes of one request for one model, waiting for the model's thread."""

    scenes: Sequence[In]
    agents: int
    deadline: float  # time.perf_counter() value
    future: asyncio.Future[BatchResult[Out]]
    loop: asyncio.AbstractEventLoop
    enqueued: float = field(default_factory=time.perf_counter)


def _resolve(future: asyncio.Future[Any], result: Any = None, error: BaseException | None = None) -> None:
    """Complete ``future`` unless its waiter is gone (runs on the event loop)."""
    if future.done():
        return
    if error is not None:
        future.set_exception(error)
    else:
        future.set_result(result)


def _post(item: WorkItem[Any, Any], result: Any = None, error: BaseException | None = None) -> None:
    """Hand a result or an error to the item's event loop (a closed loop means nobody waits)."""
    try:
        item.loop.call_soon_threadsafe(_resolve, item.future, result, error)
    except RuntimeError:
        log.debug("event loop of a work item on %s is closed; result dropped", item)


def _no_guard(_deadline: float) -> AbstractContextManager[None]:
    return contextlib.nullcontext()


class Batcher(Generic[In, Out]):
    """A bounded queue and one inference thread for one model.

    Args:
        name: model id (thread name and metric label).
        run: ``scenes -> outputs`` (same length), called on the inference thread with every scene of a
            batch, in item order.
        max_agents: agents per batch at most (an item with more runs alone).
        max_delay_s: how long a batch waits for more items after the arrival of its first one.
        queue_size: items waiting at most; :meth:`submit` raises :class:`QueueFull` beyond it.
        metrics: the app's metrics.
        retry_after_s: ``Retry-After`` of :class:`QueueFull`.
        scene_agents: agents of one scene; without it an item over ``max_agents`` runs in one call.
        guard: ``deadline -> context`` around each call of ``run`` (``deadline``: the latest deadline
            of the call's items, a ``time.perf_counter()`` value).
        release_agents: after a call with this many agents or more, return freed memory to the system.
    """

    def __init__(
        self,
        name: str,
        run: Callable[[list[In]], list[Out]],
        *,
        max_agents: int,
        max_delay_s: float,
        queue_size: int,
        metrics: ServiceMetrics,
        retry_after_s: int = 1,
        scene_agents: Callable[[In], int] | None = None,
        guard: Callable[[float], AbstractContextManager[None]] = _no_guard,
        release_agents: int | None = None,
    ) -> None:
        self.name = name
        self._scene_agents = scene_agents
        self._guard = guard
        self.release_agents = release_agents
        self._run = run
        self.max_agents = max_agents
        self.max_delay_s = max_delay_s
        self.queue_size = queue_size
        self.retry_after_s = retry_after_s
        self._metrics = metrics
        self._items: deque[WorkItem[In, Out]] = deque()
        self._cond = threading.Condition()
        self._stopping = False
        self._thread = threading.Thread(target=self._loop, name=f"mtpgo-runner-{name}", daemon=True)

    def __repr__(self) -> str:
        return f"Batcher({self.name!r}, max_agents={self.max_agents}, queue={self.depth}/{self.queue_size})"

    @property
    def depth(self) -> int:
        """Items waiting."""
        return len(self._items)

    def start(self) -> None:
        """Start the inference thread."""
        self._thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        """Finish the running batch, fail the waiting items with 503 and join the thread."""
        with self._cond:
            self._stopping = True
            pending = list(self._items)
            self._items.clear()
            self._cond.notify_all()
        for item in pending:
            _post(item, error=ModelUnavailable(f"model {self.name} is shutting down"))
        if self._thread.is_alive():
            self._thread.join(timeout)

    async def submit(self, scenes: Sequence[In], agents: int, deadline: float) -> BatchResult[Out]:
        """Queue ``scenes`` (``agents`` nodes in all) and wait for their outputs.

        Raises:
            QueueFull: the queue holds ``queue_size`` items.
            ModelUnavailable: the batcher is stopping.
            DeadlineExceeded: answered past ``deadline`` (a ``time.perf_counter()`` value).
            InferenceFailed: the batch raised.
        """
        loop = asyncio.get_running_loop()
        item: WorkItem[In, Out] = WorkItem(scenes, agents, deadline, loop.create_future(), loop)
        with self._cond:
            if self._stopping:
                raise ModelUnavailable(f"model {self.name} is shutting down")
            if len(self._items) >= self.queue_size:
                raise QueueFull(
                    f"queue of model {self.name} is full ({self.queue_size} waiting)", self.retry_after_s
                )
            self._items.append(item)
            self._metrics.queue_depth.labels(self.name).set(len(self._items))
            self._cond.notify_all()
        remaining = deadline - time.perf_counter()
        try:
            return await asyncio.wait_for(item.future, timeout=max(remaining, 0.0))
        except TimeoutError:
            raise DeadlineExceeded(
                f"no answer from model {self.name} within the request deadline "
                f"({(time.perf_counter() - item.enqueued) * 1e3:.0f} ms waited)"
            ) from None

    # ----------------------------------------------------------------------------------- runner thread

    def _take(self) -> list[WorkItem[In, Out]] | None:
        """Block for the next batch (``None`` when stopping)."""
        with self._cond:
            while not self._items and not self._stopping:
                self._cond.wait()
            if self._stopping:
                return None
            self._drop_gone()
            if not self._items:
                return []
            close_at = self._items[0].enqueued + self.max_delay_s
            while sum(i.agents for i in self._items) < self.max_agents and not self._stopping:
                remaining = close_at - time.perf_counter()
                if remaining <= 0:
                    break
                self._cond.wait(remaining)
            batch = [self._items.popleft()]
            total = batch[0].agents
            while self._items and total + self._items[0].agents <= self.max_agents:
                total += self._items[0].agents
                batch.append(self._items.popleft())
            self._metrics.queue_depth.labels(self.name).set(len(self._items))
            return batch

    def _drop_gone(self) -> None:
        """Drop queued items that will not be batched.

        Before queued items count toward a batch: forget those whose client has gone, answer those past
        their deadline (504).
        """
        now = time.perf_counter()
        if any(item.future.cancelled() or now > item.deadline for item in self._items):
            self._items = deque(self._live(list(self._items)))

    def _live(self, batch: list[WorkItem[In, Out]]) -> list[WorkItem[In, Out]]:
        """Items still worth computing: drop cancelled ones, answer expired ones with 504."""
        now = time.perf_counter()
        live = []
        for item in batch:
            if item.future.cancelled():
                continue
            if now > item.deadline:
                waited = (now - item.enqueued) * 1e3
                error = DeadlineExceeded(
                    f"request waited {waited:.0f} ms for model {self.name}, past its deadline"
                )
                _post(item, error=error)
                continue
            live.append(item)
        return live

    def _loop(self) -> None:
        while (taken := self._take()) is not None:
            batch = self._live(taken)
            if len(batch) == 1 and batch[0].agents > self.max_agents and self._scene_agents is not None:
                self._execute_chunked(batch[0])
            elif batch:
                self._execute(batch)

    def _chunks(self, scenes: Sequence[In]) -> list[list[In]]:
        """Whole scenes, greedily, at most ``max_agents`` agents per chunk (a larger scene alone)."""
        assert self._scene_agents is not None
        chunks: list[list[In]] = []
        total = 0
        for scene in scenes:
            n = self._scene_agents(scene)
            if not chunks or total + n > self.max_agents:
                chunks.append([])
                total = 0
            chunks[-1].append(scene)
            total += n
        return chunks

    def _call(self, scenes: list[In], agents: int, deadline: float) -> list[Out]:
        """One guarded call of ``run``; frees memory after a large one."""
        try:
            with self._guard(deadline):
                outputs = self._run(scenes)
        finally:
            if self.release_agents is not None and agents >= self.release_agents:
                release_memory()
        if len(outputs) != len(scenes):
            raise RuntimeError(f"runner returned {len(outputs)} outputs for {len(scenes)} scenes")
        return outputs

    def _error(self, exc: Exception, items: Sequence[WorkItem[In, Out]], scenes: int) -> ServiceError:
        """The answer for items whose call raised ``exc``."""
        if isinstance(exc, SolverBudgetExceeded):
            if time.perf_counter() > max(item.deadline for item in items):
                return DeadlineExceeded(f"model {self.name} was still computing at the request deadline")
            log.warning("model %s gave up on %d scenes: %s", self.name, scenes, exc)
            return SolverGaveUp(f"model {self.name} could not predict these scenes: {exc}")
        log.exception("batch of %d scenes failed on model %s", scenes, self.name, exc_info=exc)
        return InferenceFailed(f"inference failed on model {self.name}: {type(exc).__name__}: {exc}")

    def _execute_chunked(self, item: WorkItem[In, Out]) -> None:
        """Run one large item chunk by chunk, stopping at its deadline or its first failure."""
        start = time.perf_counter()
        outputs: list[Out] = []
        for chunk in self._chunks(item.scenes):
            if item.future.cancelled():
                return
            if time.perf_counter() > item.deadline:
                done = f"{len(outputs)} of {len(item.scenes)} scenes"
                _post(item, error=DeadlineExceeded(f"model {self.name} reached the deadline after {done}"))
                return
            assert self._scene_agents is not None
            agents = sum(self._scene_agents(s) for s in chunk)
            try:
                outputs.extend(self._call(chunk, agents, item.deadline))
            except Exception as exc:
                _post(item, error=self._error(exc, [item], len(chunk)))
                return
            self._observe(time.perf_counter() - start, agents, len(chunk))
        self._answer([item], outputs, start, time.perf_counter() - start)

    def _execute(self, batch: list[WorkItem[In, Out]]) -> None:
        scenes = [scene for item in batch for scene in item.scenes]
        agents = sum(item.agents for item in batch)
        start = time.perf_counter()
        try:
            outputs = self._call(scenes, agents, max(item.deadline for item in batch))
        except SolverBudgetExceeded as exc:
            if len(batch) > 1:  # find the items that make the solver give up: each alone
                for item in self._live(batch):
                    self._execute([item])
                return
            _post(batch[0], error=self._error(exc, batch, len(scenes)))
            return
        except Exception as exc:
            error = self._error(exc, batch, len(scenes))
            for item in batch:
                _post(item, error=error)
            return
        inference_s = time.perf_counter() - start
        self._observe(inference_s, agents, len(scenes))
        self._answer(batch, outputs, start, inference_s)

    def _observe(self, inference_s: float, agents: int, scenes: int) -> None:
        self._metrics.inference_seconds.labels(self.name).observe(inference_s)
        self._metrics.batch_agents.labels(self.name).observe(agents)
        self._metrics.batch_scenes.labels(self.name).observe(scenes)

    def _answer(
        self, batch: list[WorkItem[In, Out]], outputs: list[Out], start: float, inference_s: float
    ) -> None:
        agents = sum(item.agents for item in batch)
        scenes = sum(len(item.scenes) for item in batch)
        offset = 0
        for item in batch:
            queue_s = start - item.enqueued
            self._metrics.queue_seconds.labels(self.name).observe(queue_s)
            result = BatchResult(
                list(outputs[offset : offset + len(item.scenes)]), queue_s, inference_s, agents, scenes
            )
            offset += len(item.scenes)
            _post(item, result)
