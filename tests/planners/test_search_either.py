"""``search_either``: the search from where a walk ended, joined by turns by one from the initial state once it stalls
(planners/builtin.py), so a dead end that h_FF does not see costs a stall, not the whole time limit."""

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
