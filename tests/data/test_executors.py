"""Where planner jobs run: one job in-process, the process pool, and a worker that dies mid-job.

The Ray executor runs the pipeline's jobs in ``tests/data/test_pipeline.py``
(``test_ray_executor_runs_the_same_tasks``).
"""

from __future__ import annotations

import os
import signal

import pytest

from gideon_cd.data.executors import SolveJob, SolveResult, make_executor, solve_job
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


def job(problem: str, planner: str = "builtin") -> SolveJob:
    return SolveJob(planner, BLOCKS, problem, time_limit=30, memory_limit_mb=2048)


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
    """Its worker is killed mid-job, as the kernel's out-of-memory killer would kill it."""

    name = "killed-worker"

    def _plan(self, task, time_limit, memory_limit_mb, stats):
        os.kill(os.getpid(), signal.SIGKILL)


@pytest.mark.xfail(
    strict=True,
    reason="gideon_cd/data/executors.py ProcessExecutor: one worker killed mid-job breaks the whole "
    "ProcessPoolExecutor, so the other jobs in flight come back 'crash: worker died' although they were "
    "solvable, and the next submit raises BrokenProcessPool (the pipeline then stops with a traceback)",
)
def test_a_worker_killed_mid_job_fails_that_job_only():
    register_planner(KilledWorker.name, KilledWorker)  # before the pool forks: its workers know it
    executor = make_executor("process", 2)
    try:
        killed, solved = run_all(executor, [job(PROBLEMS[0], KilledWorker.name), job(PROBLEMS[1])])
        assert killed.status == "crash" and killed.message.startswith("worker died")
        assert solved.status == "solved"
        (after,) = run_all(executor, [job(PROBLEMS[0])])
        assert after.status == "solved"
    finally:
        executor.close(cancel=True)
