"""Problems of the examples' kind, drawn by random walks from their initial states.

Problem ``i`` has its own random stream (seeded by the text ``"<seed>/<i>"``, as the DPGC
generator seeds its problems), so the same examples and seed give the same problems, and a
resumed run can ask for problem ``i`` alone. It takes one example at random and keeps its
objects. Its initial state is the example's, or, half the time, a state a random walk reaches
from it; a second walk from there reaches the state its goal is drawn from. The goal is made
of that state's atoms of the predicates the examples' goals use, as many as the example's goal
has (fewer where the walk made fewer true), of which the share the examples had already true
initially holds initially here too (at least one does not: a problem is never solved before it
starts). The walks avoid states
they have visited as the state constraint does (:func:`gideon_cd.planners.helpful.allowed_actions`).
A problem keeps its example's function values and metric (action costs, :mod:`gideon_cd.pddl.costs`).
"""

from __future__ import annotations

import random
from dataclasses import dataclass

from gideon_cd.learning.inputs import Example, GoalProfile
from gideon_cd.pddl.logic import And, Atom, GroundAtom
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.state import State
from gideon_cd.pddl.writer import format_problem
from gideon_cd.planners.helpful import allowed_actions


@dataclass(frozen=True)
class DrawnProblem:
    """A drawn problem: its name, PDDL text and the example it was drawn from."""

    name: str
    text: str
    example: int


def walk(sim: Simulator, state: State, steps: int, rng: random.Random) -> State:
    """The state ``steps`` random actions from ``state`` reach (fewer at a dead end), avoiding visited states."""
    visits = {state: 1}
    for _ in range(steps):
        successors = dict(sim.successors(state))
        if not successors:
            break
        allowed = sorted(allowed_actions(successors, visits))
        state = successors[allowed[rng.randrange(len(allowed))]]
        visits[state] = visits.get(state, 0) + 1
    return state


def choose_goal(
    start: State, end: State, profile: GoalProfile, size: int, rng: random.Random
) -> list[GroundAtom] | None:
    """``size`` goal atoms true in ``end`` (of the profile's predicates), the profile's share of them true in
    ``start`` and at least one not; ``None`` where ``end`` makes no such atom true."""
    candidates = sorted(atom for atom in end if atom[0] in profile.predicates)
    changed = [atom for atom in candidates if atom not in start]
    kept = [atom for atom in candidates if atom in start]
    if not changed:
        return None
    new = min(len(changed), max(1, round(size * (1.0 - profile.already_true))))
    old = min(len(kept), max(0, size - new)) if profile.already_true > 0 else 0
    return sorted(rng.sample(changed, new) + rng.sample(kept, old))


def draw_problem(
    index: int, examples: list[Example], profile: GoalProfile, seed: int, walk_length: int
) -> DrawnProblem | None:
    """Problem ``index`` (see the module docstring), or ``None`` where its walks made no goal."""
    rng = random.Random(f"{seed}/{index}")
    which = rng.randrange(len(examples))
    task = examples[which].task
    sim = Simulator(task)
    start = sim.initial_state
    if rng.random() < 0.5:
        start = walk(sim, start, rng.randint(1, walk_length), rng)
    end = walk(sim, start, rng.randint(1, 2 * walk_length), rng)
    goal = choose_goal(start, end, profile, len(examples[which].goal_atoms), rng)
    if goal is None:
        return None
    name = f"learn_{index:05d}"
    objects = [(o, t) for o, t in task.objects.items() if o not in task.domain_constants]
    formula = And(tuple(Atom(atom[0], tuple(atom[1:])) for atom in goal))
    costs = {"numeric": task.numeric, "minimize_cost": task.minimize_cost}  # the example's action costs
    return DrawnProblem(name, format_problem(name, task.domain_name, objects, sorted(start), formula, **costs), which)
