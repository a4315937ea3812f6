"""``search_either``: the search from where a walk ended, joined by turns by a greedy one from the initial state once
it stalls and by a weighted one from there once that stalls too (planners/builtin.py), so a dead end or a plateau
that h_FF does not see costs a stall, not the whole time limit."""

from __future__ import annotations

import time

import pytest

from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.state import State
from gideon_cd.pddl.task import parse_task
from gideon_cd.pddl.validate import replay
from gideon_cd.planners.base import PlanFailure
from gideon_cd.planners.builtin import search_either, search_from

BITS = 18  # the trap's 2^18 states take the search far longer to exhaust than these tests' limits

TRAP_DOMAIN = """(define (domain trap) (:requirements :strips :typing :negative-preconditions) (:types bit)
  (:predicates (home) (in-trap) (stuck) (on ?b - bit) (done) (road))
  (:action enter :parameters () :precondition (home) :effect (and (not (home)) (in-trap) (stuck)))
  (:action set :parameters (?b - bit) :precondition (and (in-trap) (not (on ?b))) :effect (on ?b))
  (:action unset :parameters (?b - bit) :precondition (and (in-trap) (on ?b)) :effect (not (on ?b)))
  (:action leave :parameters () :precondition (and (in-trap) (not (stuck))) :effect (and (home) (not (in-trap))))
  (:action finish :parameters () :precondition (and (home) (road)) :effect (done)))"""


def _trap(road: bool = True) -> tuple[Simulator, State]:
    """The trap task and the state after ``enter``: h_FF ignores ``leave``'s negated precondition, so every state in
    the trap looks two steps from the goal, and none reaches it. ``road=False``: no plan from anywhere."""
    bits = " ".join(f"b{i}" for i in range(BITS))
    problem = f"(define (problem p) (:domain trap) (:objects {bits} - bit) (:init (home) {'(road)' * road})"
    sim = Simulator(parse_task(TRAP_DOMAIN, problem + " (:goal (done)))"))
    enter = next(a for a in sim.applicable(sim.initial_state) if a.name == "enter")
    return sim, sim.apply(sim.initial_state, enter)


def test_the_premise_a_search_from_the_trap_neither_finds_a_plan_nor_proves_there_is_none() -> None:
    sim, trapped = _trap()
    with pytest.raises(PlanFailure) as failure:
        search_from(sim, trapped, deadline=time.monotonic() + 1.0)
    assert failure.value.status == "timeout"


def test_a_stalled_search_from_the_trap_gives_turns_to_one_from_the_initial_state_which_finds_the_plan() -> None:
    sim, trapped = _trap()
    began = time.monotonic()
    actions, from_initial = search_either(sim, trapped, sim.initial_state, deadline=began + 20.0)
    assert from_initial and [str(a) for a in actions] == ["(finish)"]
    assert replay(sim, actions).valid
    assert time.monotonic() - began < 20.0


def test_without_a_stall_the_second_search_never_starts() -> None:
    sim, trapped = _trap()
    with pytest.raises(PlanFailure) as failure:
        search_either(sim, trapped, sim.initial_state, deadline=time.monotonic() + 1.0, stall=10**9)
    assert failure.value.status == "timeout"


def test_a_search_that_does_not_stall_plans_from_where_the_walk_ended() -> None:
    sim, _ = _trap()
    actions, from_initial = search_either(sim, sim.initial_state, sim.initial_state, deadline=time.monotonic() + 5)
    assert not from_initial and replay(sim, actions).valid


SMALL_DOMAIN = """(define (domain d) (:requirements :strips) (:predicates (a) (b) (g))
  (:action down :parameters () :precondition (a) :effect (and (b) (not (a))))
  (:action win :parameters () :precondition (and (a) (b)) :effect (g)))"""


def _small(init: str) -> tuple[Simulator, State]:
    """A two-state task from ``init`` and the state after ``down``, where nothing applies."""
    sim = Simulator(parse_task(SMALL_DOMAIN, f"(define (problem p) (:domain d) (:init {init}) (:goal (g)))"))
    down = next(a for a in sim.applicable(sim.initial_state) if a.name == "down")
    return sim, sim.apply(sim.initial_state, down)


def test_a_proved_dead_end_hands_all_turns_to_the_initial_state() -> None:
    sim, stuck = _small("(a) (b)")
    actions, from_initial = search_either(sim, stuck, sim.initial_state, deadline=time.monotonic() + 5)
    assert from_initial and [str(a) for a in actions] == ["(win)"]


def test_both_searches_exhausted_is_unsolvable() -> None:
    sim, stuck = _small("(a)")  # h_FF sees (win) after (down), which deletes (a)
    with pytest.raises(PlanFailure) as failure:
        search_either(sim, stuck, sim.initial_state, deadline=time.monotonic() + 5)
    assert failure.value.status == "unsolvable"


PLATEAU_DOMAIN = """(define (domain plateau) (:requirements :strips :typing :negative-preconditions) (:types bit cell)
  (:predicates (home) (first ?c - cell) (next ?c ?d - cell) (last ?c - cell) (at ?c - cell) (blocked) (in-trap)
    (stuck) (on ?b - bit) (road1) (road2) (road3) (done))
  (:action enter :parameters (?c - cell) :precondition (and (home) (first ?c)) :effect (and (not (home)) (at ?c)))
  (:action step :parameters (?c ?d - cell) :precondition (and (at ?c) (next ?c ?d))
    :effect (and (not (at ?c)) (at ?d)))
  (:action jump :parameters (?c - cell) :precondition (and (at ?c) (not (blocked)))
    :effect (and (not (at ?c)) (in-trap)))
  (:action fall :parameters (?c - cell) :precondition (and (at ?c) (last ?c))
    :effect (and (not (at ?c)) (in-trap) (stuck)))
  (:action set :parameters (?b - bit) :precondition (and (in-trap) (not (on ?b))) :effect (on ?b))
  (:action unset :parameters (?b - bit) :precondition (and (in-trap) (on ?b)) :effect (not (on ?b)))
  (:action shortcut :parameters () :precondition (and (in-trap) (not (stuck))) :effect (done))
  (:action walk1 :parameters () :precondition (home) :effect (and (not (home)) (road1)))
  (:action walk2 :parameters () :precondition (road1) :effect (and (not (road1)) (road2)))
  (:action walk3 :parameters () :precondition (road2) :effect (and (not (road2)) (road3)))
  (:action finish :parameters () :precondition (road3) :effect (done))
  (:action die :parameters () :precondition (home) :effect (not (home))))"""


def _plateau(cells: int = 10) -> Simulator:
    """A corridor that h_FF rates two steps from the goal all along (``jump`` is blocked, which it does not see),
    ending in the trap of :func:`_trap` rated one step away; the only plan is the four-step road, whose first
    state h_FF rates three away. Greedy search walks the corridor into the trap and never comes out; g + 3 h
    leaves the corridor for the road once its depth outweighs the road's h. ``die`` leads where nothing applies."""
    bits, names = " ".join(f"b{i}" for i in range(BITS)), [f"c{i}" for i in range(cells)]
    init = f"(home) (blocked) (first c0) (last {names[-1]}) " + " ".join(
        f"(next {a} {b})" for a, b in zip(names, names[1:], strict=False)
    )
    problem = f"(define (problem p) (:domain plateau) (:objects {bits} - bit {' '.join(names)} - cell) (:init {init})"
    return Simulator(parse_task(PLATEAU_DOMAIN, problem + " (:goal (done)))"))


def test_the_premise_greedy_search_on_the_plateau_finds_no_plan() -> None:
    sim = _plateau()
    with pytest.raises(PlanFailure) as failure:
        search_from(sim, deadline=time.monotonic() + 1.0)
    assert failure.value.status == "timeout"
    assert search_from(sim, weight=3.0, deadline=time.monotonic() + 5.0)  # and g + 3 h does


def test_once_the_greedy_search_from_the_initial_state_stalls_too_a_weighted_one_joins_and_finds_the_plan() -> None:
    sim = _plateau()
    began = time.monotonic()
    actions, from_initial = search_either(sim, sim.initial_state, sim.initial_state, deadline=began + 20.0)
    assert from_initial and [str(a) for a in actions] == ["(walk1)", "(walk2)", "(walk3)", "(finish)"]
    assert time.monotonic() - began < 20.0


def test_where_the_walk_ended_in_a_proved_dead_end_the_greedy_search_from_the_initial_state_keeps_every_turn() -> None:
    sim = _plateau()
    dead = sim.apply(sim.initial_state, next(a for a in sim.applicable(sim.initial_state) if a.name == "die"))
    with pytest.raises(PlanFailure) as failure:  # the weighted one (which solves it in well under this) never joins
        search_either(sim, dead, sim.initial_state, deadline=time.monotonic() + 1.5)
    assert failure.value.status == "timeout"
