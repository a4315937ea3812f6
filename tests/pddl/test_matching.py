"""Name invariance: a bundled domain is recognised in other people's copies, and plans come back in their names."""

from __future__ import annotations

import random
from functools import cache
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gideon_cd.pddl.logic import Atom, Formula, Quantified, conjuncts
from gideon_cd.pddl.matching import (
    DomainMatch,
    SymbolMap,
    canonical_task,
    known_domains,
    match_domain,
)
from gideon_cd.pddl.obfuscation import random_copy
from gideon_cd.pddl.plan_text import format_plan, read_plan
from gideon_cd.pddl.simulator import GroundAction
from gideon_cd.pddl.task import Task, load_task, parse_task
from gideon_cd.pddl.validate import validate_text
from gideon_cd.planners import get_planner
from gideon_cd.resources import domain_path, domains_dir
from tests.helpers.paths import FIXTURES

RENAMED = FIXTURES / "renamed"
BUNDLED = known_domains()
NEW_DOMAINS = ("blocksworld", "gripper", "logistics", "ferry", "miconic", "spanner")


def example(name: str) -> tuple[Path, Path]:
    """A small problem of each bundled domain and a valid plan for it."""
    if name in NEW_DOMAINS:
        return RENAMED / "problems" / f"{name}.pddl", RENAMED / "problems" / f"{name}.plan"
    examples = domains_dir() / name / "examples"
    return examples / "problem_00001.pddl", examples / "problem_00001.plan"


@cache
def bundled_task(name: str) -> Task:
    return load_task(BUNDLED[name], example(name)[0])


def test_the_bundled_domains_are_the_eight_this_test_knows():
    assert set(BUNDLED) == {"joint_bar", "joint_bar_25", *NEW_DOMAINS}


@pytest.mark.parametrize("name", sorted(BUNDLED))
def test_every_bundled_domain_matches_itself_and_no_other(name):
    task = bundled_task(name)
    match = match_domain(task)
    assert match is not None and match.domain == name and match.is_identity
    # By structure too (a comment makes the text differ): the same names are preferred, so the identity.
    commented = parse_task(task.domain_text + "\n; someone's copy\n", example(name)[0].read_text())
    by_structure = match_domain(commented, BUNDLED)
    assert by_structure == match and by_structure.is_identity
    for other in sorted(set(BUNDLED) - {name}):
        assert match_domain(task, {other: BUNDLED[other]}) is None, other


# --- other people's copies -------------------------------------------------------------------------

COPIES = {
    "blocksworld-copy": "blocksworld",
    "logistics-copy": "logistics",
    "gripper-obfuscated": "gripper",
}


def solve_in_user_names(domain: Path, problem: Path) -> tuple[DomainMatch, Task, list[GroundAction]]:
    """Match, canonicalise, plan on the canonical task with the builtin planner, map the plan back."""
    task = load_task(domain, problem)
    match = match_domain(task)
    assert match is not None
    canonical, renaming = canonical_task(task, match)
    result = get_planner("builtin").solve(canonical, time_limit=30)
    assert result.solved, result.message
    return match, canonical, renaming.plan_to_user(result.plan)


@pytest.mark.parametrize("copy", sorted(COPIES))
def test_a_copy_matches_its_bundled_domain_and_its_plan_comes_back_valid(copy):
    domain, problem = RENAMED / f"{copy}.pddl", RENAMED / f"{copy}-p1.pddl"
    match, canonical, plan = solve_in_user_names(domain, problem)
    assert match.domain == COPIES[copy]
    assert canonical.domain_text == BUNDLED[match.domain].read_text()  # a task over the bundled domain itself
    report = validate_text(load_task(domain, problem), plan=format_plan(plan))
    assert report.valid, report.summary()


def test_the_blocksworld_copy_maps_names_and_the_swapped_parameters():
    match = match_domain(load_task(RENAMED / "blocksworld-copy.pddl", RENAMED / "blocksworld-copy-p1.pddl"))
    assert {user: m.name for user, m in match.predicates.items()} == {
        "on": "on",
        "on-table": "ontable",
        "clear": "clear",
        "arm-empty": "handempty",
        "holding": "holding",
    }
    assert match.actions["pickup"] == SymbolMap("pick-up", (0,))
    assert match.actions["putdown"] == SymbolMap("put-down", (0,))
    # (stack ?underob ?ob) is (stack ?x ?y) with ?x = ?ob: the user's second argument comes first.
    assert match.actions["stack"] == SymbolMap("stack", (1, 0))
    assert match.actions["unstack"] == SymbolMap("unstack", (1, 0))
    assert match.types == {"object": "object"}


def test_the_upper_case_logistics_copy_reorders_drive_truck():
    match = match_domain(load_task(RENAMED / "logistics-copy.pddl", RENAMED / "logistics-copy-p1.pddl"))
    # user (?truck ?city ?from ?to) -> bundled (?truck ?loc-from ?loc-to ?city)
    assert match.actions["drive-truck"] == SymbolMap("drive-truck", (0, 2, 3, 1))
    assert match.actions["load-truck"] == SymbolMap("load-truck", (1, 0, 2))
    assert match.actions["drive-truck"].to_user(("t", "a", "b", "c")) == ("t", "c", "a", "b")


def test_the_obfuscated_gripper_is_recognised_through_every_name():
    match = match_domain(load_task(RENAMED / "gripper-obfuscated.pddl", RENAMED / "gripper-obfuscated-p1.pddl"))
    assert match.domain == "gripper"
    assert match.predicates["plonk"] == SymbolMap("at", (1, 0))
    assert match.predicates["snark"] == SymbolMap("carry", (1, 0))
    assert {user: m.name for user, m in match.predicates.items() if not m.order[1:]} == {
        "quop": "ball",
        "flimp": "free",
        "brunt": "gripper",
        "yodel": "room",
        "wemb": "at-robby",
    }
    # (yoink ?hand ?place ?thing) is (pick ?obj ?room ?gripper) backwards
    assert match.actions["yoink"] == SymbolMap("pick", (2, 1, 0))
    assert match.actions["frobnicate"] == SymbolMap("move", (1, 0))
    assert match.types == {"object": "object", "gizmo": "object"}  # one user type is no typing


DOORS = """(define (domain doors)
  (:requirements :strips :typing :negative-preconditions :universal-preconditions)
  (:types room key)
  (:constants hall - room)
  (:predicates (at ?r - room) (has ?k - key) (opens ?k - key ?r - room) (lies ?k - key ?r - room))
  (:action go :parameters (?from ?to - room ?k - key)
    :precondition (and (at ?from) (has ?k) (opens ?k ?to)) :effect (and (at ?to) (not (at ?from))))
  (:action home :parameters (?from - room)
    :precondition (and (at ?from) (not (at hall))) :effect (and (at hall) (not (at ?from))))
  (:action take :parameters (?k - key ?r - room)
    :precondition (and (at ?r) (lies ?k ?r)) :effect (and (has ?k) (not (lies ?k ?r)))))"""
DOORS_PROBLEM = """(define (problem two-doors) (:domain doors)
  (:objects r1 r2 - room k1 k2 - key)
  (:init (at hall) (lies k1 hall) (lies k2 r1) (opens k1 r1) (opens k2 r2))
  (:goal (and (at r2) (forall (?k - key) (not (lies ?k r1))))))"""
PASSAGES = """(DEFINE (DOMAIN PASSAGES)
  (:REQUIREMENTS :STRIPS :TYPING :NEGATIVE-PRECONDITIONS :UNIVERSAL-PRECONDITIONS)
  (:TYPES TOKEN CHAMBER)
  (:CONSTANTS LOBBY - CHAMBER)
  (:PREDICATES (CARRIES ?T - TOKEN) (IN ?C - CHAMBER) (RESTS ?C - CHAMBER ?T - TOKEN) (UNLOCKS ?C - CHAMBER ?T - TOKEN))
  (:ACTION GRAB :PARAMETERS (?C - CHAMBER ?T - TOKEN)
    :PRECONDITION (AND (RESTS ?C ?T) (IN ?C)) :EFFECT (AND (NOT (RESTS ?C ?T)) (CARRIES ?T)))
  (:ACTION RETREAT :PARAMETERS (?C - CHAMBER)
    :PRECONDITION (AND (NOT (IN LOBBY)) (IN ?C)) :EFFECT (AND (NOT (IN ?C)) (IN LOBBY)))
  (:ACTION WALK :PARAMETERS (?T - TOKEN ?TO - CHAMBER ?FROM - CHAMBER)
    :PRECONDITION (AND (UNLOCKS ?TO ?T) (CARRIES ?T) (IN ?FROM)) :EFFECT (AND (NOT (IN ?FROM)) (IN ?TO))))"""
PASSAGES_PROBLEM = """(DEFINE (PROBLEM TWO-PASSAGES) (:DOMAIN PASSAGES)
  (:OBJECTS VAULT ATTIC - CHAMBER BRASS IRON - TOKEN)
  (:INIT (UNLOCKS VAULT BRASS) (RESTS ATTIC BRASS) (IN LOBBY) (RESTS LOBBY IRON) (UNLOCKS ATTIC IRON))
  (:GOAL (AND (FORALL (?X - TOKEN) (NOT (RESTS ATTIC ?X))) (IN VAULT))))"""


def test_constants_types_and_a_quantified_goal_are_renamed_too():
    known = parse_task(DOORS, DOORS_PROBLEM)  # a candidate may be a loaded task, or a domain file
    copy = parse_task(PASSAGES, PASSAGES_PROBLEM)
    match = match_domain(copy, {"doors": known})
    assert match is not None and match.domain == "doors"
    assert match.constants == {"lobby": "hall"}
    assert match.types == {"object": "object", "token": "key", "chamber": "room"}
    assert match.actions["walk"] == SymbolMap("go", (2, 1, 0))
    canonical, renaming = canonical_task(copy, match)
    original, _ = canonical_task(known, match_domain(known, {"doors": known}))
    assert (canonical.init, canonical.goal, canonical.objects) == (original.init, original.goal, original.objects)
    assert "hall" in canonical.objects and any(isinstance(p, Quantified) for p in canonical.goal.parts)
    result = get_planner("builtin").solve(canonical, time_limit=30)
    plan = renaming.plan_to_user(result.plan)
    assert validate_text(PASSAGES, PASSAGES_PROBLEM, format_plan(plan)).valid
    assert {a.name for a in plan} == {"grab", "walk"}


def test_objects_no_signature_can_use_are_left_out():
    problem = (RENAMED / "blocksworld-copy-p1.pddl").read_text().replace("yellow - object", "yellow - block x")
    domain = (RENAMED / "blocksworld-copy.pddl").read_text().replace(":typing)", ":typing) (:types block)")
    domain = domain.replace("- object", "- block")
    task = parse_task(domain, problem)
    assert task.objects["x"] == "object"
    canonical, renaming = canonical_task(task, match_domain(task))
    assert len(canonical.objects) == 4 and "x" not in renaming.objects


# --- near misses -----------------------------------------------------------------------------------


def edited_blocksworld(old: str, new: str) -> Task:
    text = BUNDLED["blocksworld"].read_text()
    assert old in text
    return parse_task(text.replace(old, new, 1), example("blocksworld")[0].read_text())


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("(not (ontable ?x)) (not (clear ?x)) (not (handempty))", "(not (ontable ?x)) (not (clear ?x))"),
        ("(on ?x ?y))\n", "(on ?x ?y)\n    (extra ?x))\n"),
        ("(and (on ?x ?y) (clear ?x) (handempty)", "(and (on ?y ?x) (clear ?x) (handempty)"),
    ],
    ids=["an-effect-dropped", "an-extra-predicate", "one-atom-with-its-arguments-swapped"],
)
def test_a_near_miss_matches_nothing(old, new):
    assert match_domain(edited_blocksworld(old, new)) is None


def test_type_predicates_and_types_are_different_domains():
    typed = """(define (domain gripper-typed) (:requirements :strips :typing) (:types room ball gripper)
      (:predicates (at-robby ?r - room) (at ?b - ball ?r - room) (free ?g - gripper) (carry ?b - ball ?g - gripper))
      (:action move :parameters (?from ?to - room) :precondition (at-robby ?from)
        :effect (and (at-robby ?to) (not (at-robby ?from))))
      (:action pick :parameters (?obj - ball ?room - room ?gripper - gripper)
        :precondition (and (at ?obj ?room) (at-robby ?room) (free ?gripper))
        :effect (and (carry ?obj ?gripper) (not (at ?obj ?room)) (not (free ?gripper))))
      (:action drop :parameters (?obj - ball ?room - room ?gripper - gripper)
        :precondition (and (carry ?obj ?gripper) (at-robby ?room))
        :effect (and (at ?obj ?room) (free ?gripper) (not (carry ?obj ?gripper)))))"""
    problem = "(define (problem p) (:domain gripper-typed) (:objects r - room) (:init (at-robby r)) (:goal (and)))"
    assert match_domain(parse_task(typed, problem)) is None


def test_the_search_gives_up_within_its_budget():
    task = bundled_task("joint_bar_25")
    copy = parse_task(task.domain_text + "\n; a copy\n", example("joint_bar_25")[0].read_text())
    assert match_domain(copy, BUNDLED, budget=1) is None
    assert match_domain(copy, BUNDLED).domain == "joint_bar_25"


def test_a_match_for_another_domain_is_refused():
    match = match_domain(bundled_task("gripper"))
    with pytest.raises(ValueError, match="another domain"):
        canonical_task(bundled_task("blocksworld"), match)


# --- canonical object names ------------------------------------------------------------------------


def test_canonical_names_follow_rings_chains_and_orders():
    joint_bar, _ = canonical_task(bundled_task("joint_bar"), match_domain(bundled_task("joint_bar")))
    ring = sorted(a[1:] for a in joint_bar.init if a[0] == "angle-before")
    assert ring == sorted([(f"angle{i}", f"angle{i % 24 + 1}") for i in range(1, 25)])
    links = {a[1:] for a in joint_bar.init if a[0] == "link-before"}
    assert links == {("link1", "link2"), ("link2", "link3"), ("link3", "link4")}
    spanner, _ = canonical_task(bundled_task("spanner"), match_domain(bundled_task("spanner")))
    corridor = {a[1:] for a in spanner.init if a[0] == "link"}
    assert corridor == {("location1", "location2"), ("location2", "location3"), ("location3", "location4")}
    miconic, _ = canonical_task(bundled_task("miconic"), match_domain(bundled_task("miconic")))
    above = {a[1:] for a in miconic.init if a[0] == "above"}
    assert above == {(f"floor{i}", f"floor{j}") for i in range(1, 5) for j in range(i + 1, 5)}


def test_untyped_domains_take_prefixes_from_their_most_specific_type_predicate():
    logistics, renaming = canonical_task(bundled_task("logistics"), match_domain(bundled_task("logistics")))
    assert sorted(logistics.objects) == sorted(
        ["obj1", "obj2", "truck1", "truck2", "airplane1", "city1", "city2"]
        + ["airport1", "airport2", "location1", "location2"]
    )
    assert renaming.objects["ap1"].startswith("airport") and renaming.objects["l1"].startswith("location")
    blocks, _ = canonical_task(bundled_task("blocksworld"), match_domain(bundled_task("blocksworld")))
    assert sorted(blocks.objects) == ["obj1", "obj2", "obj3", "obj4"]


def test_a_renaming_maps_actions_both_ways():
    task = load_task(RENAMED / "gripper-obfuscated.pddl", RENAMED / "gripper-obfuscated-p1.pddl")
    _, renaming = canonical_task(task, match_domain(task))
    user = GroundAction("yoink", ("lefty", "west", "kettle"))
    canonical = renaming.action_to_canonical(user)
    assert canonical.name == "pick" and canonical.args[0].startswith("ball") and canonical.args[2].startswith("gripper")
    assert renaming.action_to_user(canonical) == user
    assert renaming.object_to_user(canonical.args[1]) == "west"
    # what an unconstrained model may write: no such action, the wrong arity, no such object
    for written in (
        GroundAction("link-to-central-grasp", canonical.args),
        GroundAction("pick", canonical.args[:2]),
        GroundAction("pick", (canonical.args[0], "room99", canonical.args[2])),
    ):
        assert renaming.action_to_user(written) == written  # left as written; the validator reports it


# --- the property: a random renaming changes nothing but the names ---------------------------------


@cache
def canonical_example(name: str):
    """The canonical task of a bundled example, its renaming, and its plan in canonical names."""
    task = bundled_task(name)
    canonical, renaming = canonical_task(task, match_domain(task))
    plan = [renaming.action_to_canonical(a) for a in read_plan(example(name)[1]).actions]
    assert validate_text(canonical, plan=format_plan(plan)).valid
    return canonical, renaming, plan


def ground_atoms(formula: Formula) -> set[tuple[str, ...]]:
    return {(a.predicate, *a.args) for a in conjuncts(formula) if isinstance(a, Atom)}


def check_random_copy(name: str, rnd: random.Random) -> None:
    canonical, renaming, plan = canonical_example(name)
    copy = random_copy(bundled_task(name), rnd)
    task = parse_task(copy.domain, copy.problem)
    match = match_domain(task)
    assert match is not None and match.domain == name
    copy_canonical, copy_renaming = canonical_task(task, match)
    assert list(copy_canonical.objects.items()) == list(canonical.objects.items())
    assert copy_canonical.init == canonical.init
    assert copy_canonical.goal == canonical.goal
    assert copy_canonical.domain_text == canonical.domain_text
    # So a deterministic planner makes the same canonical plan, and in the copy's names it is valid.
    user_plan = copy_renaming.plan_to_user(plan)
    report = validate_text(task, plan=format_plan(user_plan))
    assert report.valid, report.summary()
    # It is the original's plan renamed, up to a symmetry of the problem: where objects are
    # interchangeable (two balls in one room), either may take a canonical name. The two renamings
    # then differ by an automorphism of the canonical task.
    renamed_original = [copy.action(a) for a in renaming.plan_to_user(plan)]
    assert validate_text(task, plan=format_plan(renamed_original)).valid
    original_of = {new: old for old, new in copy.objects.items()}
    symmetry = {copy_renaming.objects[o]: renaming.objects[original_of[o]] for o in task.objects}

    def moved(atoms):
        return {(a[0], *(symmetry[x] for x in a[1:])) for a in atoms}

    assert moved(canonical.init) == canonical.init
    assert moved(ground_atoms(canonical.goal)) == ground_atoms(canonical.goal)


@pytest.mark.parametrize("name", sorted(BUNDLED))
@settings(max_examples=3, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_a_random_renaming_gives_the_same_canonical_task_and_plan(name, seed):
    check_random_copy(name, random.Random(seed))


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(BUNDLED))
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_many_random_renamings_give_the_same_canonical_task_and_plan(name, seed):
    check_random_copy(name, random.Random(seed))


def test_a_domain_with_the_very_text_of_a_candidate_parses_no_other_candidate(tmp_path):
    """First-use cost: the bundled domain's own text matches without parsing the others (here one would fail)."""
    broken = tmp_path / "broken.pddl"
    broken.write_text("(define (domain broken) (:action")
    task = load_task(domain_path("joint_bar"), domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl")
    found = match_domain(task, {"broken": broken, "joint_bar": domain_path("joint_bar")})
    assert found is not None and found.domain == "joint_bar" and found.is_identity
