"""Where planner jobs run: a local process pool (default) or a Ray cluster, behind one small interface.

A :class:`SolveJob` (planner name and options, domain and problem text, limits)
and its :class:`SolveResult` are plain picklable records, so both executors
ship them as they are. :func:`solve_job` is the one function that runs inside a worker.

Workers never outlive the process that started them: a pool worker ends when its
parent dies, even by ``kill -9`` (it would otherwise wait forever on the pool's
pipe, which its siblings keep open). A worker that dies mid-job (the kernel's
out-of-memory killer, say) costs that job one try: the process pool starts afresh
and reruns what was in flight (:data:`WORKER_DEATH_RETRIES`), and Ray reruns its
task itself (:data:`RAY_TASK_RETRIES`).
"""

from __future__ import annotations

import concurrent.futures as cf
import ctypes
import itertools
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Iterable
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any

from gideon_cd.errors import GideonError
from gideon_cd.pddl.plan_text import format_plan


@dataclass(frozen=True)
class SolveJob:
    """One planner call: which planner (and its options), the PDDL texts, the limits."""

    planner: str
    domain: str
    problem: str
    time_limit: float
    memory_limit_mb: int
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class SolveResult:
    """What a planner call gave: a status, the canonical plan text when solved, timings, a message."""

    status: str
    plan: str | None = None
    length: int = 0
    time_s: float = 0.0
    message: str = ""

    @classmethod
    def crash(cls, message: str) -> SolveResult:
        return cls("crash", message=message)


def solve_job(job: SolveJob) -> SolveResult:
    """Run one planner call and return its outcome; never raises for a planner or PDDL problem."""
    from gideon_cd.pddl.task import parse_task
    from gideon_cd.planners import get_planner

    planner = get_planner(job.planner, **job.options)
    try:
        task = parse_task(job.domain, job.problem)
        result = planner.solve(task, time_limit=job.time_limit, memory_limit_mb=job.memory_limit_mb)
    except GideonError as exc:
        return SolveResult.crash(f"input: {exc}")
    solved = result.plan is not None
    return SolveResult(
        status=result.status,
        plan=format_plan(result.plan) if solved else None,
        length=len(result.plan) if solved else 0,
        time_s=round(result.time_s, 4),
        message=result.message,
    )


_PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>
_PARENT_POLL_S = 0.5


def _end_with_parent(parent: int) -> None:
    """Pool worker initializer: end this worker as soon as ``parent`` (the process that forked it) dies.

    On Linux the kernel sends the worker SIGKILL when its parent dies (``prctl(PR_SET_PDEATHSIG)``);
    elsewhere a daemon thread polls the parent pid. Either way the check below covers a parent that
    died before the worker got here.
    """
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    else:
        threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="watch-parent").start()
    if os.getppid() != parent:
        os._exit(1)


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(_PARENT_POLL_S)
    os._exit(1)


def _noop() -> int:
    return os.getpid()


WORKER_DEATH_RETRIES = 1
"""How often the process pool reruns a job whose worker died while running it (killed for memory, say)
before it reports the job as a crash. The other jobs that the death interrupted are rerun without counting."""

_worker_slot: tuple[Any, int] | None = None
"""In a pool worker: the pool's shared slot array and the index where this worker shows the job it runs."""


def _start_worker(parent: int, slots: Any, claim: Any) -> None:
    """Pool worker initializer: end with ``parent``, and claim a ``(pid, job token)`` pair of ``slots``.

    The parent reads the slots after a worker died, to tell which job that worker was running.
    """
    global _worker_slot
    _end_with_parent(parent)
    with claim:
        index = next(i for i in range(0, len(slots), 2) if slots[i] == 0)
        slots[index] = os.getpid()
    _worker_slot = (slots, index + 1)


def _solve_in_slot(token: int, job: SolveJob) -> SolveResult:
    """:func:`solve_job` in a pool worker, with ``token`` in the worker's slot while the job runs."""
    slots, at = _worker_slot
    slots[at] = token
    try:
        return solve_job(job)
    finally:
        slots[at] = 0


@dataclass(eq=False)
class _PoolJob:
    """A job of a :class:`ProcessExecutor` (the handle ``submit`` returns); it outlives a broken pool."""

    token: int
    job: SolveJob
    future: cf.Future | None = None
    result: SolveResult | None = None  # set once known; then ``future`` is no longer looked at
    deaths: int = 0  # how often a worker died running it


class ProcessExecutor:
    """A pool of ``workers`` forked processes (planners registered before it starts are inherited).

    The workers are forked by the calling thread and end when this process dies. (On Linux, strictly,
    when that thread ends: create and use the executor in one thread, as the pipeline does; a pool that
    replaces a broken one is forked in :meth:`submit` or :meth:`wait`, so in that thread too.)

    One worker's death breaks a ``concurrent.futures`` pool as a whole: every job in it fails. So the
    executor then forks a fresh pool and submits again every job not finished, except one whose worker
    died running it more than :data:`WORKER_DEATH_RETRIES` times: that one comes back as a crash. Each
    handle gives exactly one result, so nothing is lost or journaled twice.
    """

    def __init__(self, workers: int) -> None:
        self.workers = max(1, workers)
        self._tokens = itertools.count(1)
        self._jobs: dict[int, _PoolJob] = {}  # by token: submitted, and not yet returned by :meth:`wait`
        self._start_pool()

    def _start_pool(self) -> None:
        context = multiprocessing.get_context("fork")
        self._slots = context.Array("q", 2 * self.workers, lock=False)  # no lock a dying worker could hold
        self._pool = cf.ProcessPoolExecutor(
            self.workers,
            mp_context=context,
            initializer=_start_worker,
            initargs=(os.getpid(), self._slots, context.Lock()),
        )
        # start every worker now (at the first pool, before progress threads exist, so forking never
        # copies a held lock)
        for future in [self._pool.submit(_noop) for _ in range(self.workers)]:
            future.result()
        self._processes = list(getattr(self._pool, "_processes", {}).values())

    def submit(self, job: SolveJob) -> Any:
        handle = _PoolJob(next(self._tokens), job)
        self._jobs[handle.token] = handle
        try:
            handle.future = self._pool.submit(_solve_in_slot, handle.token, job)
        except BrokenProcessPool:  # a worker died since the last wait; the fresh pool gets this job too
            self._replace_broken_pool()
        return handle

    def wait(self, handles: Iterable[Any]) -> list[tuple[Any, SolveResult]]:
        """Block until at least one handle is done; return every finished ``(handle, result)``."""
        handles = list(handles)
        while True:
            if any(_broken(h.future) for h in self._jobs.values() if h.result is None):
                self._replace_broken_pool()
            for h in handles:
                if h.result is None and h.future.done():
                    h.result = _result(h.future)
            done = [h for h in handles if h.result is not None]
            if done:
                for h in done:
                    self._jobs.pop(h.token, None)
                return [(h, h.result) for h in done]
            cf.wait([h.future for h in handles], return_when=cf.FIRST_COMPLETED)

    def _replace_broken_pool(self) -> None:
        """Fork a fresh pool after a worker died and submit there every job the broken pool did not finish."""
        self._pool.shutdown(wait=True)  # its manager has failed every unfinished job and ended the workers
        running = {self._slots[i + 1]: self._slots[i] for i in range(0, len(self._slots), 2) if self._slots[i + 1]}
        died = {}  # pid: exit code, of the workers that ended by themselves (the pool ends the rest by SIGTERM)
        for process in self._processes:
            process.join(timeout=5)
            if process.exitcode is not None and process.exitcode != -signal.SIGTERM:
                died[process.pid] = process.exitcode
        # where no worker is known to have died by itself, every job running is suspect
        suspects = {token: died.get(pid) for token, pid in running.items() if pid in died or not died}
        self._start_pool()
        for handle in self._jobs.values():  # in submission order
            if handle.result is not None or (handle.future is not None and not _broken(handle.future)):
                continue  # finished before the break: its result stands
            if handle.token in suspects:
                handle.deaths += 1
                if handle.deaths > WORKER_DEATH_RETRIES:
                    how = _how_it_ended(suspects[handle.token])
                    handle.result = SolveResult.crash(f"worker died running this job {handle.deaths} times ({how})")
                    continue
            handle.future = self._pool.submit(_solve_in_slot, handle.token, handle.job)

    def close(self, cancel: bool = False) -> None:
        if cancel:
            for process in list((getattr(self._pool, "_processes", None) or {}).values()):
                process.kill()
        self._pool.shutdown(wait=not cancel, cancel_futures=cancel)
        self._jobs.clear()


def _broken(future: cf.Future | None) -> bool:
    """Whether ``future`` failed because its pool broke (a worker died), not by the job's own doing."""
    if future is None or not future.done() or future.cancelled():
        return False
    return isinstance(future.exception(), BrokenProcessPool)


def _how_it_ended(exitcode: int | None) -> str:
    """A dead worker's exit code in words (None: not known which worker it was)."""
    if exitcode is None:
        return "how is unknown"
    if exitcode < 0:
        try:
            return f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exit code {exitcode}"


def _result(future: cf.Future) -> SolveResult:
    try:
        return future.result()
    except Exception as exc:  # raised by the job outside solve_job's own handling, or its result unpicklable
        return SolveResult.crash(f"worker failed: {type(exc).__name__}: {exc}")


RAY_TASK_RETRIES = 3
"""How often Ray reruns a job whose worker process died (killed, out of memory, a lost node) before it
reports a crash. Ray retries only such system failures; a planner's own failure is a result, not retried."""


class RayExecutor:
    """The same jobs as Ray tasks (``pip install 'gideon-cd[ray]'``); connects to ``address`` or starts one.

    A job whose worker dies is run again (:data:`RAY_TASK_RETRIES`), so losing a worker mid-run loses
    and doubles nothing: the pipeline journals each job once, when its one result arrives.
    """

    def __init__(self, workers: int, address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise GideonError("--executor ray needs Ray: pip install 'gideon-cd[ray]'") from None
        self.ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            ray.init(address=address, num_cpus=None if address else workers, include_dashboard=False)
        self._remote = ray.remote(num_cpus=1, max_retries=RAY_TASK_RETRIES, retry_exceptions=False)(solve_job)
        self._pending: set[Any] = set()
        self.workers = max(1, workers)

    def submit(self, job: SolveJob) -> Any:
        ref = self._remote.remote(job)
        self._pending.add(ref)
        return ref

    def wait(self, handles: Iterable[Any]) -> list[tuple[Any, SolveResult]]:
        """Block until at least one handle is done; return every finished ``(handle, result)``."""
        pending = list(handles)
        self.ray.wait(pending, num_returns=1)
        done, _ = self.ray.wait(pending, num_returns=len(pending), timeout=0)
        out = []
        for ref in done:
            self._pending.discard(ref)
            try:
                out.append((ref, self.ray.get(ref)))
            except Exception as exc:  # its retries used up: Ray's error says why the worker died
                first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
                out.append((ref, SolveResult.crash(f"ray task failed: {first}")))
        return out

    def close(self, cancel: bool = False) -> None:
        """Disconnect (or stop the Ray this executor started); ``cancel`` first stops the jobs still running."""
        if cancel:
            for ref in self._pending:
                self.ray.cancel(ref, force=True)
        self._pending.clear()
        if self._started:
            self.ray.shutdown()


def make_executor(kind: str, workers: int, address: str | None = None):
    if kind == "process":
        return ProcessExecutor(workers)
    if kind == "ray":
        return RayExecutor(workers, address)
    raise GideonError(f"unknown executor {kind!r}; choose process or ray")
