"""Bounded concurrency for model work: a fixed number of running jobs, a bounded FIFO queue.

The model is one shared object and CPU inference is slow, so at most
``max_concurrency`` generations run at once and at most ``queue_size`` wait for
a slot. A request beyond that is refused at once (429); one that waits longer
than its time limit is refused too (503). Nothing ever hangs.

A slot is held until the job in its worker *thread* returns, not until the
HTTP response ends: a cancelled generation keeps its slot until it has actually
stopped, so the count of running jobs is the real load on the model. It is
released before the request sees the outcome. All bookkeeping runs
on the event loop; worker threads hand results back with
``call_soon_threadsafe``.
"""

from __future__ import annotations

import asyncio
import threading
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any


class Overloaded(Exception):
    """The server cannot take this request now; ``status`` is 429 (queue full) or 503."""

    def __init__(self, message: str, status: int, retry_after_s: int = 1) -> None:
        super().__init__(message)
        self.message = message
        self.status = status
        self.retry_after_s = retry_after_s


class Admission:
    """A counting gate with a bounded waiting line; use only from the event loop thread."""

    def __init__(self, max_concurrency: int, queue_size: int) -> None:
        if max_concurrency < 1 or queue_size < 0:
            raise ValueError("max_concurrency must be >= 1 and queue_size >= 0")
        self.max_concurrency = max_concurrency
        self.queue_size = queue_size
        self.running = 0
        self._waiters: deque[asyncio.Future] = deque()

    @property
    def queued(self) -> int:
        return sum(1 for f in self._waiters if not f.done())

    async def acquire(self, timeout: float) -> None:
        """Take a slot, waiting in line at most ``timeout`` seconds; raise :class:`Overloaded` otherwise."""
        if self.running < self.max_concurrency and not self.queued:
            self.running += 1
            return
        if self.queued >= self.queue_size:
            raise Overloaded(f"server busy: {self.running} running, {self.queued} queued", 429)
        waiter = asyncio.get_running_loop().create_future()
        self._waiters.append(waiter)
        try:
            await asyncio.wait_for(asyncio.shield(waiter), timeout)
        except BaseException as exc:
            granted = waiter.done() and not waiter.cancelled()
            waiter.cancel()
            if granted:  # the slot arrived just as we gave up: pass it on
                self.release()
            if isinstance(exc, asyncio.TimeoutError):
                raise Overloaded(f"timed out after {timeout:.1f} s waiting for a free slot", 503) from None
            raise

    def release(self) -> None:
        """Give the slot to the first live waiter, or free it."""
        while self._waiters:
            waiter = self._waiters.popleft()
            if not waiter.done():
                waiter.set_result(None)
                return
        self.running -= 1


class Worker:
    """Runs blocking model work in threads and streams what it emits back to the event loop."""

    def __init__(self, admission: Admission) -> None:
        self.admission = admission
        self._pool = ThreadPoolExecutor(max_workers=admission.max_concurrency, thread_name_prefix="gideon-gen")

    def start(self, job: Callable[[Callable[[Any], None], threading.Event], Any]) -> Job:
        """Run ``job(emit, stop_event)`` in a thread; the caller must hold a slot, which the thread releases."""
        loop = asyncio.get_running_loop()
        handle = Job(loop)

        def run() -> None:
            try:
                outcome = ("done", job(handle.emit, handle.stop_event))
            except BaseException as exc:  # handed to the request, which turns it into a status
                outcome = ("error", exc)
            # The loop runs callbacks in order, so the slot is free before the
            # request sees the outcome: a client that reads its answer and then
            # asks /health finds the slot released, never still held.
            handle.call(self.admission.release)
            handle.finish(outcome)

        try:
            self._pool.submit(run)
        except RuntimeError:  # pool shut down
            self.admission.release()
            raise Overloaded("server is shutting down", 503) from None
        return handle

    def shutdown(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


class Job:
    """The event-loop side of one worker thread: a queue of emitted items and the final outcome."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self.items: asyncio.Queue = asyncio.Queue()
        self.done = threading.Event()
        self.stop_event = threading.Event()

    def call(self, fn: Callable[..., Any], *args: Any) -> None:
        try:
            self._loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # the loop is gone (server stopped); nothing left to tell
            pass

    def emit(self, item: Any) -> None:
        self.call(self.items.put_nowait, ("item", item))

    def finish(self, outcome: tuple[str, Any]) -> None:
        self.done.set()
        self.call(self.items.put_nowait, outcome)

    async def next(self, timeout: float) -> tuple[str, Any] | None:
        """The next ``("item"|"done"|"error", value)``, or ``None`` after ``timeout`` seconds."""
        try:
            return await asyncio.wait_for(self.items.get(), timeout)
        except TimeoutError:
            return None
