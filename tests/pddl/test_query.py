"""The simulator's query engine on its own: every binding under which a condition holds, equal to trying
every typed binding, with outer bindings and shadowed names.

That the lifted successors it gives equal brute-force grounding is checked in ``tests/pddl/test_simulator.py``.
"""

from __future__ import annotations

import itertools

import pytest

from gideon_cd.pddl.logic import And, Atom, Equals, Not, Or, Quantified
from gideon_cd.pddl.query import Query
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import load_task
from gideon_cd.resources import domain_path

BLOCKS = domain_path("blocksworld")


@pytest.fixture(scope="module")
def sim():
    return Simulator(load_task(BLOCKS, BLOCKS.parent / "examples" / "problem_00001.pddl"))


def every_binding(sim, variables, condition, state, outer):
    found = []
    names = [n for n, _ in variables]
    for objects in itertools.product(*(sorted(sim.task.objects_of(t)) for _, t in variables)):
        binding = {**outer, **dict(zip(names, objects))}
        if sim.holds(condition, state, binding):
            found.append(binding)
    return found


CONDITIONS = {
    "join": And((Atom("on", ("?x", "?y")), Atom("clear", ("?x",)))),
    "filter only": Not(Atom("on", ("?x", "?y"))),
    "equality": And((Atom("clear", ("?x",)), Not(Equals("?x", "?y")))),
    "disjunction": Or((Atom("ontable", ("?x",)), Atom("on", ("?y", "?x")))),
    "quantified": And((Atom("clear", ("?x",)), Quantified("exists", (("?z", "object"),), Atom("on", ("?x", "?z"))))),
    "outer": And((Atom("on", ("?x", "?o")),)),  # ?o comes from the outer binding
}


def sort(bindings):
    return sorted(tuple(sorted(b.items())) for b in bindings)


@pytest.mark.parametrize("name", CONDITIONS)
def test_solutions_are_every_typed_binding_under_which_the_condition_holds(sim, name):
    variables = (("?x", "object"), ("?y", "object"))
    outer = {"?o": sorted(sim.task.objects_of("object"))[0]}
    state = sim.initial_state
    for _ in range(4):  # along a few steps, so the facts differ
        found = list(Query(sim, variables, CONDITIONS[name]).solutions(state, outer))
        assert sort(found) == sort(every_binding(sim, variables, CONDITIONS[name], state, outer))
        state = sim.apply(state, sim.applicable(state)[0])


def test_inner_variables_shadow_outer_ones_and_a_plain_set_is_a_state(sim):
    variables = (("?x", "object"),)
    condition = Atom("clear", ("?x",))
    clear = {b for b in sim.task.objects_of("object") if ("clear", b) in sim.initial_state}
    found = Query(sim, variables, condition).solutions(set(sim.initial_state), {"?x": "not-a-block"})
    assert {b["?x"] for b in found} == clear


def test_a_condition_without_the_variables_gates_all_or_nothing(sim):
    variables = (("?x", "object"),)
    blocks = set(sim.task.objects_of("object"))
    holds = And((Atom("handempty", ()), Atom("clear", ("?x",))))
    assert {b["?x"] for b in Query(sim, variables, holds).solutions(sim.initial_state, {})} <= blocks
    fails = And((Not(Atom("handempty", ())), Atom("clear", ("?x",))))
    assert list(Query(sim, variables, fails).solutions(sim.initial_state, {})) == []
