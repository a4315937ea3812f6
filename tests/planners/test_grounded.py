"""The search's successors from the grounding (planners/grounded.py) are the simulator's: the same actions in the
same order, the same states after them, the same goal test; where they cannot be (effects with conditions, a
state the grounding did not reach) the search asks the simulator."""

from __future__ import annotations

import json
import random

import pytest

from gideon_cd.data.dpgc import scaled_sizes
from gideon_cd.data.generator import generate_problems
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.state import State
from gideon_cd.pddl.task import load_task, parse_task
from gideon_cd.pddl.validate import replay
from gideon_cd.planners.grounded import GroundedSuccessors, grounded_successors, is_strips
from gideon_cd.planners.relaxed import RelaxedTask
from gideon_cd.resources import domain_path, domains_dir, dpgc_dir

STRIPS = ["blocksworld", "ferry", "gripper", "logistics", "miconic", "spanner"]


def _sims(domain: str) -> list[Simulator]:
    example = sorted((domains_dir() / domain / "examples").glob("problem_*.pddl"))[0]
    config = json.loads((dpgc_dir() / f"{domain}.json").read_text())
    drawn = next(generate_problems(domain_path(domain), scaled_sizes(config, 2.0), 1, seed=5))
    text = domain_path(domain).read_text()
    return [Simulator(load_task(domain_path(domain), example)), Simulator(parse_task(text, drawn.text, cache=False))]


@pytest.mark.parametrize("domain", STRIPS)
def test_grounded_successors_are_the_simulators(domain: str) -> None:
    for sim in _sims(domain):
        relaxed = RelaxedTask(sim)
        grounded = grounded_successors(sim, relaxed, sim.initial_state)
        assert isinstance(grounded, GroundedSuccessors)
        rng, state = random.Random(2), sim.initial_state
        for _ in range(40):
            actions = sim.applicable(state)
            assert grounded.applicable(state) == actions
            assert grounded.goal_reached(state) == sim.goal_reached(state)
            for action in actions:
                assert grounded.apply(state, action) == sim.apply(state, action)
            if not actions:
                break
            state = sim.apply(state, rng.choice(actions))
        goal = State(sim.initial_state | grounded.goal)
        assert grounded.goal_reached(goal) and sim.goal_reached(goal)


DOORS = """(define (domain doors)
 (:requirements :typing :negative-preconditions)
 (:types room key)
 (:predicates (at ?r - room) (open ?a - room ?b - room) (wall ?a - room ?b - room) (holding ?k - key)
              (in ?k - key ?r - room) (visited ?r - room))
 (:action move :parameters (?a - room ?b - room)
  :precondition (and (at ?a) (not (at ?b)) (not (wall ?a ?b)) (open ?a ?b))
  :effect (and (at ?b) (not (at ?a)) (visited ?b)))
 (:action unlock :parameters (?a - room ?b - room ?k - key)
  :precondition (and (at ?a) (holding ?k) (not (open ?a ?b)) (not (wall ?a ?b)))
  :effect (and (open ?a ?b) (open ?b ?a)))
 (:action take :parameters (?k - key ?r - room)
  :precondition (and (at ?r) (in ?k ?r) (not (holding ?k)))
  :effect (and (holding ?k) (not (in ?k ?r))))
 (:action drop :parameters (?k - key ?r - room)
  :precondition (and (at ?r) (holding ?k))
  :effect (and (not (holding ?k)) (in ?k ?r))))"""
DOORS_PROBLEM = """(define (problem doors-1) (:domain doors)
 (:objects r0 r1 r2 r3 r4 - room k0 k1 - key)
 (:init (at r0) (in k0 r0) (in k1 r2) (open r0 r1) (open r1 r0) (wall r0 r4) (wall r4 r0) (wall r1 r4) (wall r4 r1))
 (:goal (and (visited r4) (in k0 r3))))"""


def test_negated_preconditions_are_checked_from_the_grounding_as_the_simulator_checks_them() -> None:
    """Negated fluent atoms (``(not (at ?b))``, ``(not (holding ?k))``) and negated static ones (``(not (wall ?a
    ?b))``) give the simulator's applicable actions; the lookahead takes only actions that apply; the search
    plans on the grounding, and its plan is valid."""
    from gideon_cd.planners.builtin import BuiltinPlanner

    sim = Simulator(parse_task(DOORS, DOORS_PROBLEM, cache=False))
    relaxed = RelaxedTask(sim)
    assert is_strips(sim)
    grounded = grounded_successors(sim, relaxed, sim.initial_state)
    assert isinstance(grounded, GroundedSuccessors)
    rng, state, refused = random.Random(3), sim.initial_state, 0
    for _ in range(200):
        actions = sim.applicable(state)
        assert grounded.applicable(state) == actions
        refused += sum(1 for a in grounded.actions if a not in actions and grounded._pre[a] <= state)
        for action in actions:
            assert grounded.apply(state, action) == sim.apply(state, action)
        _, _, plan = relaxed.search_evaluate(state)
        current = state
        for action, after in grounded.lookahead(relaxed, state, plan):  # each step from the one before
            assert sim.is_applicable(current, action) and sim.apply(current, action) == after
            current = after
        state = sim.apply(state, rng.choice(actions)) if rng.random() < 0.9 else sim.initial_state
    assert refused  # some states held an action's positive preconditions but not its negated ones
    result = BuiltinPlanner(weight=None).solve(sim.task, time_limit=30)
    assert result.solved and replay(sim, result.plan).valid


def test_tasks_with_conditional_effects_use_the_simulator() -> None:
    example = sorted((domains_dir() / "joint_bar" / "examples").glob("problem_*.pddl"))[0]
    sim = Simulator(load_task(domain_path("joint_bar"), example))
    assert not is_strips(sim)
    assert grounded_successors(sim, RelaxedTask(sim), sim.initial_state) is None


def test_a_state_the_grounding_did_not_reach_uses_the_simulator() -> None:
    sim = _sims("logistics")[1]
    relaxed = RelaxedTask(sim)
    assert grounded_successors(sim, relaxed, sim.initial_state) is not None
    unknown = State(sim.initial_state | {("in", "nowhere-package", "nowhere-truck")})
    assert grounded_successors(sim, relaxed, unknown) is None


def test_helpful_actions_that_break_the_relaxed_plan_rank_after_those_that_do_not() -> None:
    sim = _sims("gripper")[1]  # rooms, balls, a robot with two grippers
    relaxed = RelaxedTask(sim)
    grounded = grounded_successors(sim, relaxed, sim.initial_state)
    h, helpful, plan = relaxed.search_evaluate(sim.initial_state)
    ranks = grounded.ranks(relaxed, helpful, plan)
    assert set(ranks) == set(helpful)
    picks = [a for a in helpful if a.name == "pick"]
    moves = [a for a in helpful if a.name == "move"]
    assert picks and moves
    assert all(ranks[a] == 0 for a in picks)  # a ball the relaxed plan carries: it drops it again
    assert all(ranks[a] > 0 for a in moves)  # leaves the room whose balls the relaxed plan picks up
    for a in picks:
        assert relaxed.search_evaluate(grounded.apply(sim.initial_state, a))[0] == h - 1


@pytest.mark.parametrize("domain", STRIPS)
def test_lookahead_steps_apply_in_turn_and_never_come_back(domain: str) -> None:
    """The relaxed plan's lookahead gives the simulator's states, each step applicable where it is taken, no state
    twice (the start included), and it stops at the goal."""
    for sim in _sims(domain):
        relaxed = RelaxedTask(sim)
        grounded = grounded_successors(sim, relaxed, sim.initial_state)
        state = sim.initial_state
        for _ in range(5):
            _, _, plan = relaxed.search_evaluate(state)
            steps = grounded.lookahead(relaxed, state, plan)
            seen = {state}
            for action, after in steps:
                assert sim.is_applicable(state, action)
                assert sim.apply(state, action) == after
                assert after not in seen
                seen.add(after)
                state = after
            assert all(not sim.goal_reached(s) for _, s in steps[:-1])
            if not steps or sim.goal_reached(state):
                break


def test_lookahead_takes_many_steps_an_evaluation_on_transport() -> None:
    """On ferry at 5x the training size the greedy search evaluates fewer states than its plan has steps: each
    lookahead state carries the relaxed plan several real steps on (without it, at least one evaluation a step)."""
    from gideon_cd.planners.builtin import BuiltinPlanner

    config = json.loads((dpgc_dir() / "ferry.json").read_text())
    drawn = next(generate_problems(domain_path("ferry"), scaled_sizes(config, 5.0), 1, seed=11))
    task = parse_task(domain_path("ferry").read_text(), drawn.text, cache=False)
    result = BuiltinPlanner(weight=None, eliminate=False).solve(task, time_limit=60)
    assert result.solved
    assert result.stats["evaluated"] < len(result.plan) / 2


def test_search_states_leave_out_static_atoms_unless_the_goal_names_one() -> None:
    sim = _sims("logistics")[1]  # in-city and airport are static
    relaxed = RelaxedTask(sim)
    grounded = grounded_successors(sim, relaxed, sim.initial_state)
    static = sim.task.static_predicates
    full, searched = sim.initial_state, grounded.searched(sim.initial_state)
    assert searched == {a for a in full if a[0] not in static} and len(searched) < len(full)
    assert grounded.applicable(searched) == grounded.applicable(full)
    for action in grounded.applicable(full):
        assert grounded.apply(searched, action) == grounded.searched(grounded.apply(full, action))
    assert relaxed.search_evaluate(searched)[0] == relaxed.search_evaluate(full)[0]
    named = GroundedSuccessors(sim, relaxed)
    named.goal = named.goal | {next(a for a in full if a[0] in static)}
    assert named.searched(full) == full


def test_the_lookahead_stops_once_its_ends_seldom_come_closer(monkeypatch: pytest.MonkeyPatch) -> None:
    from gideon_cd.planners import builtin

    record = builtin._LookaheadRecord()
    for _ in range(builtin.LOOKAHEAD_TRIAL - 1):
        record.record(False)
    assert record.worth_it()  # still on trial
    record.record(False)
    assert not record.worth_it()
    record.closer = round(0.06 * record.tried) + 1  # above the share: on again
    assert record.worth_it()

    config = json.loads((dpgc_dir() / "ferry.json").read_text())
    drawn = next(generate_problems(domain_path("ferry"), scaled_sizes(config, 5.0), 1, seed=11))
    task = parse_task(domain_path("ferry").read_text(), drawn.text, cache=False)
    always = builtin.BuiltinPlanner(weight=None, eliminate=False).solve(task, time_limit=60)
    assert always.solved and always.stats["lookahead"]["closer"] > always.stats["lookahead"]["ends"] / 2
    monkeypatch.setattr(builtin, "LOOKAHEAD_TRIAL", 3)
    monkeypatch.setattr(builtin, "LOOKAHEAD_MIN_SHARE", 1.01)  # no share is enough: off after three ends
    stopped = builtin.BuiltinPlanner(weight=None, eliminate=False).solve(task, time_limit=60)
    assert stopped.solved and stopped.stats["lookahead"]["ends"] <= 4 < always.stats["lookahead"]["ends"]
    assert stopped.stats["evaluated"] > always.stats["evaluated"]  # without it, ferry needs more evaluations


@pytest.mark.parametrize("domain", STRIPS)
def test_the_compiled_ranks_are_the_python_loops(domain: str) -> None:
    from gideon_cd.planners.array_ff import ArrayRelaxation

    sim = _sims(domain)[1]
    relaxed, plain = RelaxedTask(sim), RelaxedTask(sim)
    relaxed._array = ArrayRelaxation(relaxed)  # what the search has on tasks of ARRAY_MIN_OPS operators or more
    grounded = GroundedSuccessors(sim, relaxed)
    rng, state, compared = random.Random(4), sim.initial_state, 0
    for _ in range(30):
        _, helpful, plan = relaxed.search_evaluate(state)
        if helpful:
            compared += 1
            assert grounded.ranks(relaxed, helpful, plan) == grounded.ranks(plain, helpful, plan)
        applicable = grounded.applicable(state)
        if not applicable:  # spanner's man walks one way
            break
        state = grounded.apply(state, rng.choice(applicable))
    assert compared
