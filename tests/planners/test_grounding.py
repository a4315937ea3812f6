"""The semi-naive grounding fixpoint grounds exactly what the naive one did (every round joining everything).

The naive fixpoint is kept here as the reference: the relaxed grounding before 2026-12-24, which
re-enumerated every binding of every schema in each round. Both run from the two seeds grounding
uses (every type-correct fluent atom, and the initial state alone, which takes many rounds), on every
bundled domain's examples and on problems drawn from its DPGC config.
"""

from __future__ import annotations

import json

import pytest

from gideon_cd.data.dpgc import scaled_sizes
from gideon_cd.data.generator import generate_problems
from gideon_cd.pddl.budget import CHECK_EVERY, Budget
from gideon_cd.pddl.logic import GroundAction, GroundAtom
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.state import GrowingAtoms, State
from gideon_cd.pddl.task import Task, load_task, parse_task
from gideon_cd.planners import grounding
from gideon_cd.planners.grounding import GroundedAction, _Grounder, positive_atoms
from gideon_cd.resources import domain_path, domains_dir, dpgc_dir

DOMAINS = sorted(p.name for p in domains_dir().iterdir() if (p / "examples").is_dir())


class _NaiveGrounder(_Grounder):
    """The reference: each round joins every schema's whole precondition against every atom reached."""

    def _close_unconditional(self, reach: set[GroundAtom], delta: set[GroundAtom] | None) -> None:
        budget, countdown = self.budget, CHECK_EVERY
        while True:
            state = State(reach)
            new_atoms: set[GroundAtom] = set()
            for schema, pre in self.schemas:
                names = schema.parameter_names
                for b in self.preconditions[schema.name].solutions(state, {}):
                    countdown -= 1
                    if not countdown:
                        countdown = CHECK_EVERY
                        budget.check("grounding")
                        self._check_size()
                    action = GroundAction(schema.name, tuple(b[n] for n in names))
                    if action in self.grounded:
                        continue
                    uncond = {a.ground(b) for e in self.effects[schema.name] if e.unconditional for a in e.group.adds}
                    self.grounded[action] = GroundedAction(positive_atoms(pre, b), uncond, [], b)
                    new_atoms.update(a for a in uncond if a not in reach)
            if not new_atoms:
                return
            reach |= new_atoms


def _grounded(grounder_class, task: Task, seed: frozenset[GroundAtom], conditional: str):
    grounder = grounder_class(Simulator(task, budget=Budget(max_grounding=None)), conditional)
    reach = grounder.run(seed)
    return reach, grounder.grounded


def _assert_same_grounding(task: Task, conditional: str = "needed") -> int:
    """Both fixpoints from both seeds give the same reached atoms and ground actions; the actions' count."""
    superset, _ = grounding._seed_atoms(task)
    for seed in (superset, frozenset(task.init)):
        reach, grounded = _grounded(_Grounder, task, seed, conditional)
        naive_reach, naive_grounded = _grounded(_NaiveGrounder, task, seed, conditional)
        assert reach == naive_reach
        assert grounded.keys() == naive_grounded.keys()
        for action, ground in grounded.items():
            assert ground == naive_grounded[action], action
    return len(grounded)


@pytest.mark.parametrize("domain", DOMAINS)
def test_every_bundled_example_grounds_as_the_naive_fixpoint_did(domain: str) -> None:
    examples = sorted((domains_dir() / domain / "examples").glob("*.pddl"))
    assert examples
    for problem in examples:
        assert _assert_same_grounding(load_task(domain_path(domain), problem)) > 0


@pytest.mark.parametrize("domain", [d for d in DOMAINS if (dpgc_dir() / f"{d}.json").is_file()])
def test_drawn_problems_ground_as_the_naive_fixpoint_did(domain: str) -> None:
    config = json.loads((dpgc_dir() / f"{domain}.json").read_text())
    domain_text = domain_path(domain).read_text()
    for factor, seed in ((None, 11), (1.0, 12), (2.0, 13)):
        sizes = config if factor is None else scaled_sizes(config, factor)
        for problem in generate_problems(domain_path(domain), sizes, 2, seed=seed):
            _assert_same_grounding(parse_task(domain_text, problem.text, cache=False))


def test_conditional_effects_ground_as_the_naive_fixpoint_did_in_every_mode() -> None:
    task = load_task(domain_path("joint_bar"), domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl")
    for conditional in ("needed", "all", "none"):
        _assert_same_grounding(task, conditional)


_WIRING_DOMAIN = """
(define (domain wiring)
  (:requirements :strips :typing :negative-preconditions :equality)
  (:types place - object lamp socket - place)
  (:constants l1 - lamp c0 - socket)
  (:predicates (cable ?p - place) (wired ?p - place) (link ?a - place ?b - place) (key) (power) (lit ?l - lamp)
               (looped ?p - place) (marked ?p - place) (spare ?p - place)
               (joined ?a - place ?b - place) (fused ?p - place) (tagged ?p - place))
  (:action join :parameters (?a - place ?b - place)
    :precondition (and (wired ?a) (wired ?b) (not (= ?a ?b))) :effect (joined ?a ?b))
  (:action fuse :parameters (?p - place) :precondition (joined ?p ?p) :effect (fused ?p))
  (:action tag :parameters (?q - place) :precondition (joined c0 ?q) :effect (tagged ?q))
  (:action repair :parameters (?p - place) :precondition (and (spare ?p) (power)) :effect (wired ?p))
  (:action wire :parameters (?p - place) :precondition (cable ?p) :effect (wired ?p))
  (:action get-key :parameters (?p - place) :precondition (and (wired ?p) (link ?p ?p)) :effect (key))
  (:action flip :parameters () :precondition (key) :effect (power))
  (:action light :parameters (?l - lamp) :precondition (and (power) (wired ?l)) :effect (lit ?l))
  (:action loop :parameters (?p - place ?q - place)
    :precondition (and (link ?p ?q) (wired ?q) (not (= ?p ?q))) :effect (looped ?p))
  (:action mark :parameters (?p - place) :precondition (and (wired l1) (looped ?p)) :effect (marked ?p)))
"""
_WIRING_PROBLEM = """
(define (problem wiring-1) (:domain wiring)
  (:objects l2 - lamp s1 s2 s3 - socket)
  (:init (cable s1) (cable s2) (cable l2) (cable l1) (link s2 s2) (link s1 l2) (link l1 s1) (spare s3))
  (:goal (and (lit l2) (marked s1))))
"""


def test_atoms_without_variables_types_constants_and_repeated_variables_ground_as_before() -> None:
    # (power) is reached only in the third round, after which `light` must join again; `light` takes lamps
    # only, though `wired` holds of sockets too (of s3 only after (power)); `mark` names the constant l1,
    # `get-key` repeats ?p; `fuse` (a repeated variable) and `tag` (the constant c0, never wired) never apply
    task = parse_task(_WIRING_DOMAIN, _WIRING_PROBLEM, cache=False)
    reach, grounded = _grounded(_Grounder, task, frozenset(task.init), "needed")
    assert {("lit", "l2"), ("marked", "s1"), ("marked", "l1")} <= reach and ("lit", "s1") not in reach
    assert ("wired", "s3") in reach and GroundAction("light", ("l2",)) in grounded
    assert not any(action.name == "light" and action.args != ("l2",) and action.args != ("l1",) for action in grounded)
    assert GroundAction("loop", ("s2", "s2")) not in grounded
    assert ("joined", "s1", "s2") in reach and not any(action.name in ("fuse", "tag") for action in grounded)
    _assert_same_grounding(task)


def test_growing_atoms_answer_the_lookups_a_state_does() -> None:
    atoms = [("on", "a", "b"), ("on", "b", "c"), ("clear", "a"), ("on", "c", "a")]
    growing = GrowingAtoms(atoms[:2])
    assert growing.matching("on", 2, "b") == [("on", "a", "b")]  # a table built before more atoms come
    growing.update(atoms[2:] + atoms[:1])
    state = State(atoms)
    assert len(growing) == len(state) and set(growing) == state and ("clear", "a") in growing
    for predicate, position, value in (("on", 1, "c"), ("on", 2, "a"), ("on", 2, "b"), ("clear", 1, "a")):
        assert sorted(growing.matching(predicate, position, value)) == state.matching(predicate, position, value)
    assert {p: sorted(v) for p, v in growing.index().items()} == state.index()
