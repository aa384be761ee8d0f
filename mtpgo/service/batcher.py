"""Dynamic batching: one inference thread per model merges concurrent requests into one graph batch.

Requests enter a bounded queue as :class:`WorkItem` s (the scenes of one request for one model) and wait
on an asyncio future. The model's thread takes the oldest item, waits up to ``max_delay_s`` after that
item's arrival for more, and runs every item that fits in ``max_agents`` as one call of ``run``
(greedy, in arrival order; an item larger than the limit runs alone). Before running it drops items whose
client is gone (future cancelled) and answers those past their deadline with
:class:`~mtpgo.service.errors.DeadlineExceeded`. An exception in ``run`` fails only that batch's items
(:class:`~mtpgo.service.errors.InferenceFailed`); the thread goes on with the next batch.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from mtpgo.service.errors import DeadlineExceeded, InferenceFailed, ModelUnavailable, QueueFull, ServiceError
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
    ) -> None:
        self.name = name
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
            if batch:
                self._execute(batch)

    def _execute(self, batch: list[WorkItem[In, Out]]) -> None:
        scenes = [scene for item in batch for scene in item.scenes]
        agents = sum(item.agents for item in batch)
        start = time.perf_counter()
        try:
            outputs = self._run(scenes)
            if len(outputs) != len(scenes):
                raise RuntimeError(f"runner returned {len(outputs)} outputs for {len(scenes)} scenes")
        except Exception as exc:
            log.exception("batch of %d scenes failed on model %s", len(scenes), self.name)
            error: ServiceError = InferenceFailed(
                f"inference failed on model {self.name}: {type(exc).__name__}: {exc}"
            )
            for item in batch:
                _post(item, error=error)
            return
        inference_s = time.perf_counter() - start
        self._metrics.inference_seconds.labels(self.name).observe(inference_s)
        self._metrics.batch_agents.labels(self.name).observe(agents)
        self._metrics.batch_scenes.labels(self.name).observe(len(scenes))
        offset = 0
        for item in batch:
            queue_s = start - item.enqueued
            self._metrics.queue_seconds.labels(self.name).observe(queue_s)
            result = BatchResult(
                list(outputs[offset : offset + len(item.scenes)]), queue_s, inference_s, agents, len(scenes)
            )
            offset += len(item.scenes)
            _post(item, result)
