"""What ``learn`` refuses at once (with file, line and column), and the problems its random walks draw."""

from __future__ import annotations

from pathlib import Path

import pytest

from gideon_cd.cli import main
from gideon_cd.learning import draw_problem, goal_profile, read_examples
from gideon_cd.learning.inputs import goal_atoms
from gideon_cd.pddl.task import parse_task

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "learning"
DOMAIN = FIXTURES / "domain.pddl"
EXAMPLES = [FIXTURES / f"p{i}.pddl" for i in (1, 2, 3)]

NUMERIC = """\
(define (domain fuel)
  (:requirements :strips)
  (:predicates (at-start))
  (:functions (fuel))
  (:action refuel :parameters () :precondition (at-start) :effect (increase (fuel) 1)))
"""
DURATIVE = """\
(define (domain slow)
  (:requirements :strips :durative-actions)
  (:predicates (done))
  (:durative-action work :parameters () :duration (= ?duration 2)
    :condition (at start (not (done))) :effect (at end (done))))
"""
BROKEN = """\
(define (domain broken)
  (:requirements :strips)
  (:predicates (done)
  (:action work :parameters () :precondition (not (done)) :effect (done)))
"""


@pytest.mark.parametrize(
    ("text", "place", "reason"),
    [
        (NUMERIC, ":4:3:", "learn cannot handle this domain: requirement :numeric-fluents is not supported"),
        (DURATIVE, ":2:26:", "learn cannot handle this domain: requirement :durative-actions is not supported"),
        (BROKEN, ":", ""),
    ],
    ids=["numeric-fluents", "durative-actions", "unparsable"],
)
def test_a_domain_learn_cannot_handle_is_refused_at_once_with_the_reason(tmp_path, capsys, text, place, reason):
    domain = tmp_path / "domain.pddl"
    domain.write_text(text)
    out = tmp_path / "dk"
    assert main(["learn", str(domain), str(EXAMPLES[0]), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {domain}{place}"), err
    assert reason in err and "\n" not in err
    assert not out.exists()  # refused before anything is written


def test_a_goal_that_is_not_a_conjunction_of_atoms_is_refused_naming_the_problem(tmp_path, capsys):
    problem = tmp_path / "or_goal.pddl"
    problem.write_text(EXAMPLES[0].read_text().replace("(and (at parcel1 room1))", "(or (at parcel1 room1) (free))"))
    assert main(["learn", str(DOMAIN), str(problem), "--out", str(tmp_path / "dk"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"error: {problem}: learn handles goals that are conjunctions of atoms; this goal has a Or part" in err


def test_a_folder_of_examples_is_read_in_name_order_without_its_domain_file():
    examples = read_examples(DOMAIN, [FIXTURES])
    assert [e.path.name for e in examples] == ["p1.pddl", "p2.pddl", "p3.pddl"]
    profile = goal_profile(examples)
    assert profile.predicates == {"at"} and profile.sizes == (1, 2, 2) and profile.already_true == 0.0


def test_drawn_problems_are_reproducible_of_the_examples_kind_and_not_solved_initially():
    examples = read_examples(DOMAIN, EXAMPLES)
    profile = goal_profile(examples)
    drawn = [draw_problem(i, examples, profile, seed=3, walk_length=6) for i in range(30)]
    again = [draw_problem(i, examples, profile, seed=3, walk_length=6) for i in range(30)]
    assert [d and d.text for d in drawn] == [d and d.text for d in again]
    made = [d for d in drawn if d is not None]
    assert len(made) >= 10
    domain_text = DOMAIN.read_text()
    for problem in made:
        task = parse_task(domain_text, problem.text)  # written by the package's writer, read back by its parser
        example = examples[problem.example].task
        assert task.objects == example.objects
        goal = set(goal_atoms(task.goal))
        assert {atom[0] for atom in goal} == {"at"} and 1 <= len(goal) <= len(examples[problem.example].goal_atoms)
        assert not goal <= task.init  # at least one goal atom is false initially
    assert len({d.text for d in made}) > len(made) // 2


COSTS = FIXTURES.parent / "costs"


def test_a_domain_with_action_costs_is_learned_from_and_its_drawn_problems_keep_the_costs():
    examples = read_examples(COSTS / "domain.pddl", [COSTS / "p1.pddl", COSTS / "p2.pddl"])
    assert all(example.task.action_costs for example in examples)
    profile = goal_profile(examples)
    made = [d for d in (draw_problem(i, examples, profile, seed=1, walk_length=4) for i in range(20)) if d]
    assert made
    for problem in made:
        task = parse_task((COSTS / "domain.pddl").read_text(), problem.text)
        example = examples[problem.example].task
        assert task.numeric == example.numeric and task.action_costs  # the example's road lengths and metric


def test_a_numeric_effect_beyond_action_costs_is_refused_at_once_with_its_place(tmp_path, capsys):
    domain = tmp_path / "domain.pddl"
    text = (COSTS / "domain.pddl").read_text().replace("(increase (total-cost) 2)", "(decrease (total-cost) 2)")
    domain.write_text(text)
    assert main(["learn", str(domain), str(COSTS / "p1.pddl"), "--out", str(tmp_path / "dk"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    line = text[: text.index("(decrease")].count("\n") + 1
    column = text.index("(decrease") - text.rfind("\n", 0, text.index("(decrease"))
    assert err.startswith(f"error: {domain}:{line}:{column}: learn cannot handle this domain: the numeric effect")
    assert not (tmp_path / "dk").exists()
