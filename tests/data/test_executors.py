"""Where planner jobs run: one job in-process, the process pool, and a worker that dies mid-job.

The Ray executor runs the pipeline's jobs in ``tests/data/test_pipeline.py``
(``test_ray_executor_runs_the_same_tasks``).
"""

from __future__ import annotations

import os
import signal
import time

import pytest

from gideon_cd.data.executors import WORKER_DEATH_RETRIES, SolveJob, SolveResult, make_executor, solve_job
from gideon_cd.errors import GideonError
from gideon_cd.pddl.plan_text import format_plan, parse_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import parse_task
from gideon_cd.pddl.validate import replay
from gideon_cd.planners import BuiltinPlanner, register_planner
from gideon_cd.resources import domain_path

BLOCKS = domain_path("blocksworld").read_text()
PROBLEMS = [p.read_text() for p in sorted(domain_path("blocksworld").parent.glob("examples/*.pddl"))[:2]]
UNSOLVABLE = """(define (problem loop) (:domain blocksworld) (:objects b1 b2)
  (:init (handempty) (ontable b1) (ontable b2) (clear b1) (clear b2))
  (:goal (and (on b1 b2) (on b2 b1))))"""


def job(problem: str, planner: str = "builtin", **options) -> SolveJob:
    return SolveJob(planner, BLOCKS, problem, time_limit=30, memory_limit_mb=2048, options=options)


def test_a_job_gives_the_canonical_plan_text_of_a_valid_plan():
    result = solve_job(job(PROBLEMS[0]))
    assert result.status == "solved" and result.time_s > 0
    actions = parse_plan(result.plan).actions
    assert result.plan == format_plan(actions) and result.length == len(actions)
    assert replay(Simulator(parse_task(BLOCKS, PROBLEMS[0])), actions).valid


def test_a_planners_failure_and_bad_pddl_are_results_not_exceptions():
    unsolvable = solve_job(job(UNSOLVABLE))
    assert (unsolvable.status, unsolvable.plan, unsolvable.length) == ("unsolvable", None, 0)
    broken = solve_job(job("(define (problem p"))
    assert broken.status == "crash" and broken.message.startswith("input: ") and broken.plan is None


def run_all(executor, jobs: list[SolveJob]) -> list[SolveResult]:
    handles = {executor.submit(j): i for i, j in enumerate(jobs)}
    results: dict[int, SolveResult] = {}
    pending = set(handles)
    while pending:
        for handle, result in executor.wait(pending):
            assert handle in pending  # one result a job: none lost, none doubled
            pending.discard(handle)
            results[handles[handle]] = result
    return [results[i] for i in range(len(jobs))]


def test_the_process_pool_gives_each_job_its_own_result():
    executor = make_executor("process", 2)
    try:
        results = run_all(executor, [job(PROBLEMS[0]), job(UNSOLVABLE), job(PROBLEMS[1])])
    finally:
        executor.close()
    assert [r.status for r in results] == ["solved", "unsolvable", "solved"]
    assert results[0].plan == solve_job(job(PROBLEMS[0])).plan


def test_an_unknown_executor_is_bad_input():
    with pytest.raises(GideonError, match="unknown executor 'threads'; choose process or ray"):
        make_executor("threads", 1)


class KilledWorker(BuiltinPlanner):
    """Its worker is killed mid-job, as the kernel's out-of-memory killer would kill it: on every run, or
    on the first ``kills`` runs only. Each run adds a line to ``log`` first, when given."""

    name = "killed-worker"

    def __init__(self, log: str | None = None, kills: int | None = None) -> None:
        super().__init__()
        self.log, self.kills = log, kills

    def _plan(self, task, time_limit, memory_limit_mb, stats):
        runs = _count_run(self.log)
        if self.kills is None or runs <= self.kills:
            os.kill(os.getpid(), signal.SIGKILL)
        return super()._plan(task, time_limit, memory_limit_mb, stats)


class SlowSolver(BuiltinPlanner):
    """Solves after ``seconds``: long enough to be mid-job when a sibling worker dies."""

    name = "slow-solver"

    def __init__(self, log: str | None = None, seconds: float = 2.0) -> None:
        super().__init__()
        self.log, self.seconds = log, seconds

    def _plan(self, task, time_limit, memory_limit_mb, stats):
        _count_run(self.log)
        time.sleep(self.seconds)
        return super()._plan(task, time_limit, memory_limit_mb, stats)


def _count_run(log: str | None) -> int:
    """Add a line to ``log`` and return how many it has (0 without a log)."""
    if log is None:
        return 0
    with open(log, "a") as handle:
        handle.write("run\n")
    with open(log) as handle:
        return len(handle.readlines())


def lines(path) -> int:
    return len(path.read_text().splitlines()) if path.exists() else 0


@pytest.fixture
def pool():
    for planner in (KilledWorker, SlowSolver):  # before the pool forks: its workers know them
        register_planner(planner.name, planner)
    executor = make_executor("process", 2)
    yield executor
    executor.close(cancel=True)


def test_a_worker_killed_mid_job_fails_that_job_only(pool, tmp_path):
    killed_log, slow_log = tmp_path / "killed.log", tmp_path / "slow.log"
    jobs = [
        job(PROBLEMS[0], KilledWorker.name, log=str(killed_log)),
        job(PROBLEMS[1], SlowSolver.name, log=str(slow_log)),  # running beside it at every death
        *(job(p) for p in (PROBLEMS[0], UNSOLVABLE, PROBLEMS[1])),  # waiting in the pool's queue
    ]
    killed, slow, *rest = run_all(pool, jobs)
    runs = WORKER_DEATH_RETRIES + 1
    assert killed.status == "crash" and killed.plan is None
    assert killed.message == f"worker died running this job {runs} times (killed by SIGKILL)"
    assert lines(killed_log) == runs  # retried, and no more than allowed
    assert slow.status == "solved" and slow.plan == solve_job(job(PROBLEMS[1])).plan
    assert lines(slow_log) >= 1  # rerun after each death that cut it off, without counting against it
    assert [r.status for r in rest] == ["solved", "unsolvable", "solved"]
    assert rest[0].plan == solve_job(job(PROBLEMS[0])).plan
    (after,) = run_all(pool, [job(PROBLEMS[0])])  # the executor goes on working after the deaths
    assert after.status == "solved"


def test_a_job_whose_worker_died_only_once_succeeds_on_its_rerun(pool, tmp_path):
    log = tmp_path / "killed.log"
    (result,) = run_all(pool, [job(PROBLEMS[0], KilledWorker.name, log=str(log), kills=1)])
    assert result.status == "solved" and result.plan == solve_job(job(PROBLEMS[0])).plan
    assert lines(log) == 2
