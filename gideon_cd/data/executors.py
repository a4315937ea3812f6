"""Where planner jobs run: a local process pool (default) or a Ray cluster, behind one small interface.

A :class:`SolveJob` (planner name and options, domain and problem text, limits)
and its :class:`SolveResult` are plain picklable records, so both executors
ship them as they are. :func:`solve_job` is the one function that runs inside a worker.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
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


def _noop() -> int:
    return os.getpid()


class ProcessExecutor:
    """A pool of ``workers`` forked processes (planners registered before it starts are inherited)."""

    def __init__(self, workers: int) -> None:
        self.workers = max(1, workers)
        self._pool = cf.ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("fork"))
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


class RayExecutor:
    """The same jobs as Ray tasks (``pip install 'gideon-cd[ray]'``); connects to ``address`` or starts one."""

    def __init__(self, workers: int, address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise GideonError("--executor ray needs Ray: pip install 'gideon-cd[ray]'") from None
        self.ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            ray.init(address=address, num_cpus=None if address else workers, include_dashboard=False)
        self._remote = ray.remote(num_cpus=1)(solve_job)
        self.workers = max(1, workers)

    def submit(self, job: SolveJob) -> Any:
        return self._remote.remote(job)

    def wait(self, handles: Iterable[Any]) -> list[tuple[Any, SolveResult]]:
        pending = list(handles)
        done, _ = self.ray.wait(pending, num_returns=1)
        out = []
        for ref in done:
            try:
                out.append((ref, self.ray.get(ref)))
            except Exception as exc:
                out.append((ref, SolveResult.crash(str(exc))))
        return out

    def close(self, cancel: bool = False) -> None:
        if self._started:
            self.ray.shutdown()


def make_executor(kind: str, workers: int, address: str | None = None):
    if kind == "process":
        return ProcessExecutor(workers)
    if kind == "ray":
        return RayExecutor(workers, address)
    raise GideonError(f"unknown executor {kind!r}; choose process or ray")
