"""Solve one problem with the package's planners in turn, under a time limit each, keeping the first valid plan.

Every planner's :meth:`~gideon_cd.planners.base.Planner.solve` replays its plan with our
simulator's validator before calling it solved, so a plan kept here is a valid plan.
The default order is the builtin h_FF search (in process, fast on small problems) and
then Fast Downward lama-first, where the installed ``up-fast-downward`` has it.
"""

from __future__ import annotations

from dataclasses import dataclass

from gideon_cd.pddl.costs import Number
from gideon_cd.pddl.plan_text import format_plan
from gideon_cd.pddl.task import Task
from gideon_cd.planners.registry import get_planner

DEFAULT_PLANNERS = ("builtin", "fast-downward")


@dataclass(frozen=True)
class Solution:
    """The outcome of :func:`solve`: a plan (canonical text) or why there is none."""

    status: str  # "solved", else the last planner's failure status
    plan: str = ""
    length: int = 0
    planner: str = ""
    seconds: float = 0.0
    cost: Number = 0  # the plan's cost: its length, unless the task has action costs


def usable_planners(names: tuple[str, ...]) -> tuple[str, ...]:
    """The planners of ``names`` that can run on this machine, in order (unknown names are an error)."""
    return tuple(name for name in names if get_planner(name).available()[0])


def solve(task: Task, planners: tuple[str, ...], time_limit: float, memory_limit_mb: int = 2048) -> Solution:
    """The first valid plan of ``planners`` in turn, each under ``time_limit`` seconds."""
    seconds = 0.0
    status = "unavailable"
    for name in planners:
        result = get_planner(name).solve(task, time_limit=time_limit, memory_limit_mb=memory_limit_mb)
        seconds += result.time_s
        status = result.status
        if result.solved and result.plan is not None:
            plan = result.plan
            return Solution("solved", format_plan(plan), len(plan), name, round(seconds, 3), task.plan_cost(plan))
    return Solution(status, seconds=round(seconds, 3))
