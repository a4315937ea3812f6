"""The compiled h_FF (planners/array_ff.py) computes what its naive reference (a heap Dijkstra) computes, and the
builtin search on it finds the plans it finds on the reference.

Both break ties between achievers by (cost, operator index); the h_add costs are RelaxedTask's own."""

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
from gideon_cd.planners.array_ff import ArrayRelaxation, reference_evaluate
from gideon_cd.planners.builtin import search_from
from gideon_cd.planners.grounding import grounds_from_init
from gideon_cd.planners.relaxed import ARRAY_MIN_OPS, INF, RelaxedTask
from gideon_cd.resources import domain_path, domains_dir, dpgc_dir

DOMAINS = sorted(p.name for p in domains_dir().iterdir() if (p / "examples").is_dir())


def _walk_states(sim: Simulator, steps: int, seed: int) -> list[State]:
    rng, state, states = random.Random(seed), sim.initial_state, [sim.initial_state]
    for _ in range(steps):
        actions = sim.applicable(state)
        if not actions:
            break
        state = sim.apply(state, rng.choice(actions))
        states.append(state)
    return states


def _drawn(domain: str, factor: float, seed: int = 37) -> Simulator:
    config = json.loads((dpgc_dir() / f"{domain}.json").read_text())
    problem = next(generate_problems(domain_path(domain), scaled_sizes(config, factor), 1, seed=seed))
    return Simulator(parse_task(domain_path(domain).read_text(), problem.text, cache=False))


def _agrees(sim: Simulator, steps: int = 12) -> None:
    relaxed = RelaxedTask(sim)
    fast = ArrayRelaxation(relaxed)
    for state in _walk_states(sim, steps, seed=3):
        got = fast.evaluate(state)
        assert got == reference_evaluate(relaxed, state)
        h, _ = relaxed.evaluate(state)
        assert (got[0] == INF) == (h == INF)  # the same dead ends as RelaxedTask's (only ties may differ)


@pytest.mark.parametrize("domain", DOMAINS)
def test_every_bundled_example_evaluates_as_the_reference(domain: str) -> None:
    for problem in sorted((domains_dir() / domain / "examples").glob("problem_*.pddl"))[:3]:
        _agrees(Simulator(load_task(domain_path(domain), problem)))


@pytest.mark.parametrize("domain", ["blocksworld", "ferry", "gripper", "logistics", "miconic", "spanner"])
def test_drawn_problems_evaluate_as_the_reference(domain: str) -> None:
    _agrees(_drawn(domain, 2.0), steps=20)


def test_states_beyond_the_trimmed_lists_and_dead_ends_evaluate_as_the_reference() -> None:
    sim = _drawn("logistics", 1.0)
    assert not grounds_from_init(sim.task)  # grounded from every type-correct atom: it holds any state's operators
    relaxed = RelaxedTask(sim)
    fast = ArrayRelaxation(relaxed)
    assert fast.live is not fast.full  # logistics has operators no state from its initial state fires
    everywhere = State(sim.initial_state | {a for a in relaxed.atoms if a[0] == "at"})  # beyond init's reach
    stranded = State(a for a in sim.initial_state if a[0] != "at" or not a[1].startswith("truck"))  # no trucks
    for state in (everywhere, stranded):
        assert fast.evaluate(state) == reference_evaluate(relaxed, state)


class _ArrayTask(RelaxedTask):
    """The search on the compiled h_FF whatever the task's size."""

    def search_evaluate(self, state):
        if self._array is None:
            self._array = ArrayRelaxation(self)
        return self._array.evaluate(state)


class _ReferenceTask(RelaxedTask):
    def search_evaluate(self, state):
        return reference_evaluate(self, state)


@pytest.mark.parametrize("domain", ["blocksworld", "ferry", "logistics"])
def test_the_search_on_the_compiled_h_ff_finds_the_reference_plans(domain: str) -> None:
    sim = _drawn(domain, 2.0)
    found = search_from(sim, relaxed=_ArrayTask(sim), weight=None)
    assert found == search_from(sim, relaxed=_ReferenceTask(sim), weight=None)
    assert replay(sim, found, sim.initial_state).valid


@pytest.mark.slow
def test_large_tasks_search_on_the_compiled_h_ff_small_ones_on_relaxed_task() -> None:
    small_sim = _drawn("blocksworld", 1.0)
    small = RelaxedTask(small_sim)
    assert len(small.ops) < ARRAY_MIN_OPS
    assert small.search_evaluate(small_sim.initial_state) == small.evaluate_plan(small_sim.initial_state)
    assert small._array is None
    sim = _drawn("blocksworld", 10.0)
    large = RelaxedTask(sim)
    assert len(large.ops) >= ARRAY_MIN_OPS
    assert large.search_evaluate(sim.initial_state) == reference_evaluate(large, sim.initial_state)
    assert large._array is not None


def test_costs_past_the_buckets_are_computed_again_with_more() -> None:
    sim = _drawn("blocksworld", 2.0)
    relaxed = RelaxedTask(sim)
    fast = ArrayRelaxation(relaxed)
    fast._levels = 2  # every cost from 2 on is past the buckets
    state = _walk_states(sim, 5, seed=1)[-1]
    assert fast.evaluate(state) == reference_evaluate(relaxed, state)
    assert fast._levels > 2
