"""Random copies of a task: every name new, the same task underneath, and the map that carries plans over.

That the domain matcher recognises such copies is checked in ``tests/pddl/test_matching.py``.
"""

from __future__ import annotations

import random

import pytest

from gideon_cd.pddl.obfuscation import random_copy
from gideon_cd.pddl.plan_text import read_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import load_task, parse_task
from gideon_cd.pddl.validate import replay
from gideon_cd.resources import bundled_domains, domain_path


def example(name: str):
    domain = domain_path(name)
    problem = sorted(domain.parent.glob("examples/*.pddl"))[0]
    return load_task(domain, problem), read_plan(problem.with_suffix(".plan")).actions


@pytest.mark.parametrize("name", bundled_domains())
def test_a_copy_is_the_same_task_under_new_names_and_the_plan_carries_over(name):
    task, plan = example(name)
    copy = random_copy(task, random.Random(7))
    renamed = parse_task(copy.domain, copy.problem)
    assert len(renamed.objects) == len(task.objects) and len(renamed.init) == len(task.init)
    assert len(renamed.actions) == len(task.actions)
    assert set(copy.objects) == set(task.objects)
    assert not set(copy.objects.values()) & set(task.objects)  # every object has a new name
    assert {new for new, _ in copy.actions.values()}.isdisjoint(a.name for a in task.actions)
    report = replay(Simulator(renamed), [copy.action(a) for a in plan])
    assert report.valid, report.failure


def test_the_same_seed_gives_the_same_copy_and_another_seed_another():
    task, _ = example("gripper")
    first, again = random_copy(task, random.Random(3)), random_copy(task, random.Random(3))
    assert (first.domain, first.problem) == (again.domain, again.problem)
    other = random_copy(task, random.Random(4))
    assert other.domain != first.domain and other.objects != first.objects
