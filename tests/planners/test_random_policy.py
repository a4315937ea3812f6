"""The no-model baseline: random applicable actions with loop avoidance, deterministic per problem."""

from __future__ import annotations

from gideon_cd.pddl.shorten import shorten_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import load_task, parse_task
from gideon_cd.planners import get_planner
from gideon_cd.resources import domain_path


def example(domain: str, n: int = 1):
    path = domain_path(domain)
    return load_task(path, path.parent / "examples" / f"problem_0000{n}.pddl")


def test_a_random_walk_is_executable_loop_free_and_repeatable() -> None:
    task = example("gripper")
    first = get_planner("random", max_steps=60).solve(task, time_limit=10)
    again = get_planner("random", max_steps=60).solve(task, time_limit=10)
    assert first.status == again.status and first.stats == again.stats
    other = get_planner("random", max_steps=60, seed=1).solve(task, time_limit=10)
    assert first.status in ("solved", "step-limit") and other.status in ("solved", "step-limit")


TWO_BLOCKS = """(define (problem two) (:domain blocksworld) (:objects a b c)
  (:init (handempty) (ontable a) (ontable b) (ontable c) (clear a) (clear b) (clear c))
  (:goal (and (on a b) (on b c))))"""


def test_loop_avoidance_goes_back_only_when_every_way_on_was_seen() -> None:
    blocks = domain_path("blocksworld")
    task = parse_task(blocks.read_text(), TWO_BLOCKS)
    sim = Simulator(task)
    for seed in range(20):
        result = get_planner("random", seed=seed).solve(task, time_limit=10)
        assert result.status == "solved", result.message
        state, seen = sim.initial_state, {sim.initial_state}
        for action in result.plan:
            after = sim.apply(state, action)
            if after in seen:  # only when every way on had been seen already
                assert {s for _, s in sim.successors(state)} <= seen, f"seed {seed} went back needlessly"
            state = after
            seen.add(state)


def test_a_dead_end_is_a_status_not_a_crash() -> None:
    task = example("spanner")
    statuses = {get_planner("random", seed=s, max_steps=50).solve(task, time_limit=10).status for s in range(12)}
    assert statuses <= {"solved", "dead-end", "step-limit"}
    assert "dead-end" in statuses, "walking past the spanners leaves the man stuck at the gate"


def test_the_no_model_alias() -> None:
    assert get_planner("no-model").name == "random"


def test_the_helpful_walk_takes_a_helpful_action_wherever_one_is_new() -> None:
    from gideon_cd.planners.helpful import helpful_set

    for domain in ("gripper", "blocksworld", "ferry"):
        task = example(domain)
        sim = Simulator(task)
        result = get_planner("random-helpful", max_steps=200, shorten=False).solve(task, time_limit=10)
        assert result.status == "solved", (domain, result.message)
        state, seen = sim.initial_state, {sim.initial_state}
        for action in result.plan:
            line = helpful_set(sim, state)
            if any(sim.apply(state, a) not in seen for a in line):
                assert action in line, (domain, str(action))
            state = sim.apply(state, action)
            seen.add(state)


def test_the_walk_is_shortened_as_plan_shortens_a_models_plan() -> None:
    task = example("blocksworld")
    walked = get_planner("random-helpful", max_steps=300, shorten=False).solve(task, time_limit=10)
    short = get_planner("random-helpful", max_steps=300).solve(task, time_limit=10)
    assert walked.status == short.status == "solved"
    assert short.stats["written"] == len(walked.plan) > len(short.plan)
    assert short.plan == shorten_plan(Simulator(task), walked.plan)
