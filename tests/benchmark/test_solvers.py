"""One solver on one problem, scored alike for all: benchmark modes, the time limit, and planner rows.

A model's rows (``run_model_many``, ``model_plan``) are checked end to end in ``test_bench.py``.
"""

from __future__ import annotations

import json

import pytest

from gideon_cd.benchmark import RunSettings, load_split
from gideon_cd.benchmark.results import ResultRow
from gideon_cd.benchmark.solvers import ANYTIME, check_bench_mode, finish_row, plan_options, run_planner
from gideon_cd.errors import GideonError
from gideon_cd.pddl.plan_text import format_plan, read_plan
from gideon_cd.planners import get_planner
from gideon_cd.planners.base import PlanFailure, Planner
from gideon_cd.resources import domain_path

BLOCKS = domain_path("blocksworld")
PROBLEM = BLOCKS.parent / "examples" / "problem_00001.pddl"
PLAN = read_plan(PROBLEM.with_suffix(".plan")).actions


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    split = tmp_path_factory.mktemp("split") / "test.json"
    record = {"instruction": BLOCKS.read_text(), "input": PROBLEM.read_text(), "output": format_plan(PLAN)}
    split.write_text(json.dumps([{**record, "id": "bw1"}]))
    return load_split(split)[0]


def test_benchmark_modes_are_the_decoding_modes_and_anytime_search():
    assert [check_bench_mode(m) for m in ("free", "grammar", "state", "search", ANYTIME)] == [
        "free", "grammar", "state", "search", "search+anytime",
    ]  # fmt: skip
    assert plan_options("state") == ("state", False) and plan_options(ANYTIME) == ("search", True)
    with pytest.raises(GideonError, match="unknown benchmark mode 'beam'; choose from free, grammar, state, search"):
        check_bench_mode("beam")


def test_a_valid_plan_fills_in_the_row(problem):
    row = ResultRow(problem.id, problem.domain, "x", "planner", "solved", False, 0, 0.5)
    finish_row(row, problem, PLAN, RunSettings())
    assert row.valid and row.goal_reached and row.failure is None
    assert row.steps == row.executable_steps == row.reference_steps == len(PLAN)
    assert row.size == 6 and row.plan == format_plan(PLAN)
    assert row.val_valid is None  # VAL not asked


def test_a_plan_solved_after_the_limit_is_a_timeout_with_the_reason_added(problem):
    row = ResultRow(problem.id, problem.domain, "x", "planner", "solved", False, 0, 2.5, message="greedy")
    finish_row(row, problem, PLAN, RunSettings(time_limit=2.0))
    assert row.status == "timeout" and not row.valid and row.goal_reached  # the plan itself is fine
    assert row.message == "greedy; finished after the 2 s limit"


@pytest.mark.parametrize(
    "status, actions, syntax_error, failure",
    [
        ("solved", [], None, "no plan"),
        ("solved", PLAN[:2], None, "goal not reached; unmet: "),
        ("solved", PLAN[1:], None, "step 1 (put-down b4): "),
        ("solved", PLAN, "line 3: not a plan", "line 3: not a plan"),
        ("step-limit", PLAN, None, None),
    ],
)
def test_every_way_a_run_falls_short_is_invalid_and_says_why(problem, status, actions, syntax_error, failure):
    row = ResultRow(problem.id, problem.domain, "x", "model", status, True, 0, 0.1)
    finish_row(row, problem, actions, RunSettings(), syntax_error)
    assert not row.valid and row.steps == len(actions)
    assert (row.failure is None) if failure is None else row.failure.startswith(failure), row.failure


def test_a_planner_row_holds_its_own_time_count_and_the_first_action_at_its_end(problem):
    row = run_planner(problem, get_planner("builtin"), RunSettings(time_limit=30))
    assert (row.solver, row.kind, row.status, row.valid) == ("builtin", "planner", "solved", True)
    assert row.first_action_s == row.time_s >= row.solver_time_s > 0
    assert row.nodes >= 1 and row.model is None and row.mode is None and row.tokens is None


class GivesUp(Planner):
    name = "gives-up"

    def _plan(self, task, time_limit, memory_limit_mb, stats):
        stats["expanded"] = 3
        raise PlanFailure("unsolvable", "proved no plan")


class Refuses(Planner):
    name = "refuses"

    def solve(self, domain, problem=None, time_limit=60.0, memory_limit_mb=2048):
        raise GideonError("this planner takes no typed domains")

    def _plan(self, task, time_limit, memory_limit_mb, stats):
        raise AssertionError("not reached")


def test_a_planner_failure_and_a_refusal_are_rows_not_errors(problem):
    failed = run_planner(problem, GivesUp(), RunSettings())
    assert (failed.status, failed.valid, failed.message, failed.nodes) == ("unsolvable", False, "proved no plan", 3)
    assert failed.first_action_s is None and failed.failure == "no plan" and failed.plan == ""
    refused = run_planner(problem, Refuses(), RunSettings())
    assert (refused.status, refused.valid, refused.message) == ("error", False, "this planner takes no typed domains")
    assert refused.time_s >= 0 and refused.steps == 0
