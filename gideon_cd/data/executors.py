"""Where planner jobs run: a local process pool (default) or a Ray cluster, behind one small interface.

A :class:`SolveJob` (planner name and options, domain and problem text, limits)
and its :class:`SolveResult` are plain picklable records, so both executors
ship them as they are. :func:`solve_job` is the one function that runs inside a worker.

Workers never outlive the process that started them: a pool worker ends when its
parent dies, even by ``kill -9`` (it would otherwise wait forever on the pool's
pipe, which its siblings keep open), and a Ray task whose worker process dies is
run again by Ray.
"""

from __future__ import annotations

import concurrent.futures as cf
import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Iterable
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


class ProcessExecutor:
    """A pool of ``workers`` forked processes (planners registered before it starts are inherited).

    The workers are all forked here, by the calling thread, and end when this process dies. (On Linux,
    strictly, when that thread ends: create and use the executor in one thread, as the pipeline does.)
    """

    def __init__(self, workers: int) -> None:
        self.workers = max(1, workers)
        self._pool = cf.ProcessPoolExecutor(
            self.workers,
            mp_context=multiprocessing.get_context("fork"),
            initializer=_end_with_parent,
            initargs=(os.getpid(),),
        )
        # start every worker now, before progress threads exist, so forking never copies a held lock
        for future in [self._pool.submit(_noop) for _ in range(self.workers)]:
            future.result()

    def submit(self, job: SolveJob) -> Any:
        return self._pool.submit(solve_job, job)

    def wait(self, handles: Iterable[Any]) -> list[tuple[Any, SolveResult]]:
        """Block until at least one handle is done; return every finished ``(handle, result)``."""
        done, _ = cf.wait(list(handles), return_when=cf.FIRST_COMPLETED)
        return [(h, _result(h)) for h in done]

    def close(self, cancel: bool = False) -> None:
        if cancel:
            for process in list(getattr(self._pool, "_processes", {}).values()):
                process.kill()
        self._pool.shutdown(wait=not cancel, cancel_futures=cancel)


def _result(future: cf.Future) -> SolveResult:
    try:
        return future.result()
    except Exception as exc:  # a worker killed by the OS (e.g. out of memory) breaks its future only
        return SolveResult.crash(f"worker died: {exc}")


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
