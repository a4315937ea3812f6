"""Planners on a domain with action costs: the cost effects change no step, each solved plan has its cost, and
Fast Downward reads the costs from the re-serialised files (its optimal search finds the cheapest plan)."""

from __future__ import annotations

import pytest

from gideon_cd.pddl.task import load_task
from gideon_cd.planners.fast_downward import FastDownwardPlanner, driver_path
from gideon_cd.planners.registry import get_planner
from tests.helpers.paths import FIXTURES

COSTS = FIXTURES / "costs"


@pytest.mark.parametrize("problem", ["p1", "p2", "unit"])
def test_builtin_plans_a_cost_domain_and_reports_the_cost(problem) -> None:
    task = load_task(COSTS / "domain.pddl", COSTS / f"{problem}.pddl")
    result = get_planner("builtin").solve(task, time_limit=30)
    assert result.solved and result.plan
    assert result.cost == task.plan_cost(result.plan)
    assert (result.cost == len(result.plan)) == (problem == "unit")  # p1, p2: the costs are not the lengths


@pytest.mark.slow
@pytest.mark.skipif(driver_path() is None, reason="Fast Downward is not installed")
def test_fast_downward_reads_the_action_costs() -> None:
    task = load_task(COSTS / "domain.pddl", COSTS / "p1.pddl")
    optimal = FastDownwardPlanner(search=["astar(blind())"]).solve(task, time_limit=60)
    assert optimal.solved and optimal.cost == 6 and len(optimal.plan) == 6  # the long way round is the cheap one
    first = get_planner("fast-downward").solve(task, time_limit=60)
    assert first.solved and first.cost == task.plan_cost(first.plan) >= 6
    unit = load_task(COSTS / "domain.pddl", COSTS / "unit.pddl")  # no metric: unit costs, the short way
    shortest = FastDownwardPlanner(search=["astar(blind())"]).solve(unit, time_limit=60)
    assert shortest.solved and shortest.cost == len(shortest.plan) == 4
