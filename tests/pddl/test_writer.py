"""The canonical PDDL re-serialisation loads back into the same task."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import Task, load_task, parse_task
from gideon_cd.pddl.validate import validate_text
from gideon_cd.pddl.writer import write_domain, write_problem
from tests.helpers.paths import CORE_FIXTURES

FIXTURES = CORE_FIXTURES
JB = FIXTURES / "joint_bar"
PAIRS = [
    (FIXTURES / "blocks.pddl", FIXTURES / "blocks-p1.pddl"),
    (FIXTURES / "adl.pddl", FIXTURES / "adl-p1.pddl"),
    (JB / "no-macro" / "domain.pddl", JB / "no-macro" / "00001.pddl"),
    (JB / "macro" / "domain.pddl", JB / "macro" / "00001.pddl"),
]
FIELDS = ("domain_name", "problem_name", "type_parents", "objects", "domain_constants", "predicates", "init", "goal")


def load(domain, problem) -> Task:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_task(domain, problem)


@pytest.mark.parametrize("domain,problem", PAIRS, ids=lambda p: p.parent.name + "/" + p.name)
def test_round_trip(domain: Path, problem: Path) -> None:
    task = load(domain, problem)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the written problem names the domain it was written with
        again = parse_task(write_domain(task), write_problem(task), cache=False)
    for field in FIELDS:
        assert getattr(again, field) == getattr(task, field), field
    assert [(a.name, a.parameters, a.precondition) for a in again.actions] == [
        (a.name, a.parameters, a.precondition) for a in task.actions
    ]
    assert [set(a.effects) for a in again.actions] == [set(a.effects) for a in task.actions]
    assert write_domain(again) == write_domain(task) and write_problem(again) == write_problem(task)
    assert "?j -joint" not in write_domain(task)


def test_written_files_validate_the_same_plans() -> None:
    task = load(JB / "no-macro" / "domain.pddl", JB / "no-macro" / "00001.pddl")
    plan = (JB / "no-macro" / "00001.probe.plan").read_text()
    assert validate_text(write_domain(task), write_problem(task), plan).valid


def test_write_problem_with_another_initial_state() -> None:
    task = load(JB / "no-macro" / "domain.pddl", JB / "no-macro" / "00001.pddl")
    sim = Simulator(task)
    state = sim.apply(sim.initial_state, sim.applicable(sim.initial_state)[0])
    text = write_problem(task, init=state, name="replan-1")
    again = parse_task(task.domain_text, text)
    assert again.problem_name == "replan-1" and again.init == state and again.goal == task.goal
