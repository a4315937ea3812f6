"""plan_many() / stream_plan_many(): the plans plan() gives one by one, many problems decoded together."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from gideon_cd.errors import GideonError, ModelError
from gideon_cd.lm.batch import plan_many, stream_plan_many
from gideon_cd.lm.loading import load_model
from gideon_cd.lm.planning import PlannedStep, PlanResult, plan
from gideon_cd.pddl.task import Task, load_task
from gideon_cd.resources import bundled_domains, default_model_dir, domain_path, domains_dir
from tests.helpers.tiny_models import build_model, tiny

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def example_tasks(names: tuple[str, ...] | None = None) -> list[Task]:
    """Every bundled domain's example problems (domains/*/examples), loaded."""
    tasks = []
    for name in names or bundled_domains():
        for problem in sorted((Path(domains_dir()) / name / "examples").glob("*.pddl")):
            tasks.append(load_task(domain_path(name), problem))
    return tasks


@pytest.fixture(scope="module")
def stepwise():
    tokenizer = tiny("byte_bpe")[1]
    return build_model(tokenizer, seed=1, prompt_format="step"), tokenizer


@pytest.fixture(scope="module")
def whole_plan():
    return tiny("byte_bpe")


def same_plan(alone: PlanResult, together: PlanResult) -> None:
    assert together.actions == alone.actions
    assert together.status == alone.status and together.text == alone.text
    assert together.tokens_generated == alone.tokens_generated
    assert together.report == alone.report and together.mode == alone.mode


def check_greedy_identity(model, mode: str, batch_size: int, max_steps: int, **options) -> None:
    tasks = example_tasks()
    alone = [plan(task, None, model, mode, max_steps=max_steps, **options) for task in tasks]
    together = plan_many(tasks, model, mode, batch_size=batch_size, max_steps=max_steps, **options)
    assert len(together) == len(alone)
    for one, many in zip(alone, together):
        same_plan(one, many)


MODES = [pytest.param("state", marks=pytest.mark.slow), "free", "grammar"]  # state mode writes every step: slowest


@pytest.mark.parametrize("mode", MODES)
def test_stepwise_greedy_plans_are_those_of_plan_one_by_one(stepwise, mode):
    # 5 rows for the examples of 8 domains: rows are refilled as plans end, prompts of different lengths share a batch
    check_greedy_identity(stepwise, mode, batch_size=5, max_steps=4)


@pytest.mark.parametrize("mode", MODES)
def test_whole_plan_greedy_plans_are_those_of_plan_one_by_one(whole_plan, mode):
    check_greedy_identity(whole_plan, mode, batch_size=7, max_steps=3)


def test_search_mode_runs_problem_by_problem_with_the_same_plans(stepwise):
    tasks = example_tasks(("joint_bar", "gripper"))
    alone = [plan(task, None, stepwise, "search", max_steps=3, max_nodes=5) for task in tasks]
    for one, many in zip(alone, plan_many(tasks, stepwise, "search", max_steps=3, max_nodes=5)):
        assert many.actions == one.actions and many.status == one.status
        assert many.search.nodes_expanded == one.search.nodes_expanded


def test_stream_events_are_each_problems_steps_then_its_result(stepwise):
    tasks = example_tasks(("joint_bar", "ferry"))
    events = list(stream_plan_many(tasks, stepwise, "state", batch_size=2, max_steps=3))
    assert {index for index, _ in events} == set(range(len(tasks)))
    for index in range(len(tasks)):
        items = [item for i, item in events if i == index]
        steps, result = items[:-1], items[-1]
        assert all(isinstance(s, PlannedStep) for s in steps) and isinstance(result, PlanResult)
        assert [s.action for s in steps] == result.actions and [s.index for s in steps] == list(range(len(steps)))
        assert result.report.failure is None  # the constraint and the fallback search keep every step legal
        assert result.solved and result.found_by in ("model", "model+search")  # the search ends a walk cut at 3
        assert result.search_steps is None or len(result.actions) == 3 + result.search_steps
    walks = list(stream_plan_many(tasks, stepwise, "state", batch_size=2, max_steps=3, fallback=None))
    assert all(len(item.actions) == 3 for _, item in walks if isinstance(item, PlanResult))  # the model alone


def test_problems_as_file_pairs_and_batch_sizes_from_one_to_more_than_problems(stepwise):
    examples = domains_dir() / "joint_bar" / "examples"
    pairs = [(domain_path("joint_bar"), examples / f"problem_0000{i}.pddl") for i in (1, 2, 3)]
    expected = [plan(d, p, stepwise, max_steps=2).actions for d, p in pairs]
    for batch_size in (1, 2, 8):
        assert [r.actions for r in plan_many(pairs, stepwise, batch_size=batch_size, max_steps=2)] == expected
    assert plan_many([], stepwise) == []


def test_bad_problems_raise_or_take_their_place(stepwise, tmp_path):
    broken = tmp_path / "broken.pddl"
    broken.write_text("(define (problem")
    good = (domain_path("joint_bar"), domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl")
    with pytest.raises(GideonError):
        plan_many([good, (domain_path("joint_bar"), broken)], stepwise, max_steps=1)
    results = plan_many([good, (domain_path("joint_bar"), broken), good], stepwise, max_steps=1, return_exceptions=True)
    assert isinstance(results[1], GideonError) and results[1].file == str(broken)
    assert results[0].actions == results[2].actions and results[0].solved
    with pytest.raises(GideonError, match="batch_size"):
        plan_many([good], stepwise, batch_size=0)


def test_cancel_and_timeout_end_every_plan(stepwise):
    tasks = example_tasks(("joint_bar",))
    event = threading.Event()
    event.set()
    assert {r.status for r in plan_many(tasks, stepwise, max_steps=50, stop_event=event)} == {"cancelled"}
    assert {r.status for r in plan_many(tasks, stepwise, max_steps=50, time_limit=0.0)} == {"timeout"}


@pytest.mark.slow
def test_bundled_default_model_batched_plans_are_its_plans_one_by_one():
    if not (default_model_dir() / "config.json").is_file():
        with pytest.raises(ModelError):
            load_model(None)
        return
    tasks = example_tasks(("joint_bar", "joint_bar_25"))
    alone = [plan(task, None, None, max_steps=60) for task in tasks]
    for one, many in zip(alone, plan_many(tasks, None, batch_size=4, max_steps=60)):
        same_plan(one, many)


def test_each_row_falls_back_alone_as_plan_does_with_the_bundled_model():
    """A row whose walk ends short of the goal hands over to the search on its own: every result is plan()'s,
    and a walk into a dead end is searched again from the start (plan_many returns plans whole)."""
    from gideon_cd.pddl.task import parse_task
    from tests.lm.test_planning import ONE_WAY_DOMAIN, ONE_WAY_PROBLEM

    examples = sorted((domains_dir() / "blocksworld" / "examples").glob("problem_*.pddl"))[:3]
    pairs = [(domain_path("blocksworld"), p) for p in examples]
    many = plan_many(pairs, max_steps=2, workers=1)
    alone = [plan(d, p, max_steps=2) for d, p in pairs]
    assert [r.actions for r in many] == [r.actions for r in alone] and all(r.solved for r in many)
    assert [r.found_by for r in many] == [r.found_by for r in alone] and "model+search" in {r.found_by for r in many}
    dead_end = plan_many([parse_task(ONE_WAY_DOMAIN, ONE_WAY_PROBLEM)], any_domain=True, max_steps=3, workers=1)
    assert dead_end[0].solved and dead_end[0].found_by == "search"
