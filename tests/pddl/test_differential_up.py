"""Differential validation against an independent validator: unified-planning's SequentialPlanValidator.

Both get the same task (unified-planning reads gideon-cd's canonical re-serialisation) and
the same plans: random walks of applicable actions and their mutations (a step dropped,
two steps swapped, an argument replaced); they must agree on every verdict.
"""

from __future__ import annotations

import random
import warnings
from pathlib import Path

import pytest

from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.plan_text import parse_plan, read_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import Task, load_task
from gideon_cd.pddl.validate import replay
from gideon_cd.pddl.writer import write_domain, write_problem
from tests.helpers.paths import CORE_FIXTURES

up = pytest.importorskip("unified_planning")
from unified_planning.engines import SequentialPlanValidator  # noqa: E402
from unified_planning.engines.results import ValidationResultStatus  # noqa: E402
from unified_planning.io import PDDLReader  # noqa: E402
from unified_planning.plans import ActionInstance, SequentialPlan  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # unified-planning's pyparsing calls
FIXTURES = CORE_FIXTURES
JB = FIXTURES / "joint_bar"
# Actions whose effects add and delete one atom at once: unified-planning refuses those
# (a conflicting-effects error) where PDDL says "delete, then add"; they are tested elsewhere.
CONFLICTING = {"stay", "light"}


def up_problem(task: Task, tmp: Path):
    (tmp / "d.pddl").write_text(write_domain(task))
    (tmp / "p.pddl").write_text(write_problem(task))
    return PDDLReader().parse_problem(str(tmp / "d.pddl"), str(tmp / "p.pddl"))


def up_valid(problem, actions: list[GroundAction]) -> bool:
    plan = SequentialPlan(
        [ActionInstance(problem.action(a.name), [problem.object(x) for x in a.args]) for a in actions]
    )
    return SequentialPlanValidator().validate(problem, plan).status == ValidationResultStatus.VALID


def walk(sim: Simulator, rng: random.Random, length: int) -> list[GroundAction]:
    state, actions = sim.initial_state, []
    for _ in range(length):
        options = [a for a in sim.applicable(state) if a.name not in CONFLICTING]
        if not options:
            break
        actions.append(rng.choice(options))
        state = sim.apply(state, actions[-1])
    return actions


def mutations(task: Task, plan: list[GroundAction], rng: random.Random) -> list[list[GroundAction]]:
    found = []
    if plan:
        i = rng.randrange(len(plan))
        found.append(plan[:i] + plan[i + 1 :])
        step = plan[i]
        if step.args:
            j = rng.randrange(len(step.args))
            typ = task.action_by_name[step.name].parameters[j][1]
            other = rng.choice(task.objects_of(typ))
            found.append(
                plan[:i] + [GroundAction(step.name, step.args[:j] + (other,) + step.args[j + 1 :])] + plan[i + 1 :]
            )
    if len(plan) >= 2:
        i, j = sorted(rng.sample(range(len(plan)), 2))
        swapped = list(plan)
        swapped[i], swapped[j] = swapped[j], swapped[i]
        found.append(swapped)
    return found


def agree(task: Task, problem, plans: list[list[GroundAction]]) -> tuple[int, int]:
    sim = Simulator(task)
    counts = [0, 0]
    for plan in plans:
        ours = replay(sim, plan).valid
        assert up_valid(problem, plan) == ours, [str(a) for a in plan]
        counts[ours] += 1
    return counts[1], counts[0]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["blocks", "adl"])
def test_agrees_on_small_domains(tmp_path, name) -> None:
    task = load_task(FIXTURES / f"{name}.pddl", FIXTURES / f"{name}-p1.pddl")
    problem = up_problem(task, tmp_path)
    rng = random.Random(2024)
    sim = Simulator(task)
    plans = []
    for _ in range(8):
        plan = walk(sim, rng, rng.randint(1, 7))
        plans += [plan, *mutations(task, plan, rng)]
    if name == "adl":
        solution = [
            parse_plan(f"({s})").actions[0]
            for s in (
                "pick k1 hall",
                "move hall kitchen",
                "pick master kitchen",
                "move kitchen vault",
                "drop-all vault",
            )
        ]
        plans += [solution, *mutations(task, solution, rng)]
    valid, invalid = agree(task, problem, plans)
    assert invalid > 0


@pytest.mark.slow
def test_agrees_on_a_joint_bar_plan(tmp_path) -> None:
    """A joint-bar plan whose turns move the joints after them (conditional effects), and one mutation.

    On four angles: unified-planning takes about 10 s a plan on the 24 angles of the reference
    problems, and under a second on these.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        task = load_task(JB / "no-macro" / "domain.pddl", JB / "no-macro" / "four-angles.pddl")
    problem = up_problem(task, tmp_path)
    plan = read_plan(JB / "no-macro" / "four-angles.plan").actions
    valid, invalid = agree(task, problem, [plan, plan[:3] + plan[4:]])
    assert (valid, invalid) == (1, 1)
