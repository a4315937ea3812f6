"""h_FF as a bucket queue over integer costs computes what the float Dijkstra over a heap did, and the
builtin search and its action elimination find the plans they found before.

The reference below is ``RelaxedTask``'s h_add and relaxed-plan extraction as they were before
2026-12-24 (costs as floats, a binary heap of (cost, atom)); the values, the helpful actions and the
achievers behind them must agree on every bundled domain's examples and on drawn problems, along
random walks, including states the initial state's relaxation does not reach.
"""

from __future__ import annotations

import heapq
import json
import random
import time

import pytest

from gideon_cd.data.dpgc import scaled_sizes
from gideon_cd.data.generator import generate_problems
from gideon_cd.pddl.budget import Budget
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.state import State
from gideon_cd.pddl.task import load_task, parse_task
from gideon_cd.planners import get_planner
from gideon_cd.planners.builtin import eliminate_actions, search_from
from gideon_cd.planners.relaxed import INF, UNREACHED, RelaxedTask
from gideon_cd.resources import domain_path, domains_dir, dpgc_dir

DOMAINS = sorted(p.name for p in domains_dir().iterdir() if (p / "examples").is_dir())


def reference_initial_costs(relaxed: RelaxedTask, state) -> tuple[list[float], list[int], list[tuple[float, int]]]:
    """Costs 0 for the atoms of ``state`` and 1 for what operators without preconditions add; the heap."""
    aid, adds = relaxed.atom_id, relaxed.op_adds
    cost = [INF] * len(relaxed.atoms)
    achiever = [-1] * len(relaxed.atoms)
    heap: list[tuple[float, int]] = []
    for atom in state:
        i = aid.get(atom)
        if i is not None:
            cost[i] = 0.0
            heap.append((0.0, i))
    heapq.heapify(heap)
    for o in relaxed.no_pre_ops:
        for q in adds[o]:
            if 1.0 < cost[q]:
                cost[q], achiever[q] = 1.0, o
                heapq.heappush(heap, (1.0, q))
    return cost, achiever, heap


def reference_h_add(relaxed: RelaxedTask, state) -> tuple[list[float], list[int]]:
    """Each atom's h_add cost (floats, inf unreached) and cheapest achiever, by a heap, until every goal has a cost."""
    adds = relaxed.op_adds
    cost, achiever, heap = reference_initial_costs(relaxed, state)
    reach = relaxed._reach_of_init
    trimmed = reach is not None and all(reach[i] for c, i in heap if c == 0.0)
    pre_of = relaxed._live_pre_of if trimmed else relaxed.pre_of
    remaining = relaxed.op_pre_count.copy()
    total = [0.0] * len(remaining)
    goals = relaxed.goal_ids
    open_goals = sum(1 for g in goals if cost[g] == INF)
    done = [False] * len(cost)
    while heap and open_goals:
        c, p = heapq.heappop(heap)
        if done[p] or c > cost[p]:
            continue
        done[p] = True
        for o in pre_of[p]:
            total[o] += c
            remaining[o] -= 1
            if remaining[o] == 0:
                new = total[o] + 1.0
                for q in adds[o]:
                    if new < cost[q]:
                        if cost[q] == INF and q in goals:
                            open_goals -= 1
                        cost[q], achiever[q] = new, o
                        heapq.heappush(heap, (new, q))
    return cost, achiever


def reference_evaluate(relaxed: RelaxedTask, state) -> tuple[float, list[GroundAction]]:
    """h_FF and the helpful actions from :func:`reference_h_add`, read back as before."""
    h, helpful, _ = reference_evaluate_plan(relaxed, state)
    return h, helpful


def reference_evaluate_plan(relaxed: RelaxedTask, state) -> tuple[float, list[GroundAction], set[int]]:
    """:func:`reference_evaluate`'s values and the relaxed plan's operators (what the search ranks by)."""
    if relaxed.goal_unreachable:
        return INF, [], set()
    cost, achiever = reference_h_add(relaxed, state)
    if any(cost[g] == INF for g in relaxed.goal_ids):
        return INF, [], set()
    ops = relaxed.ops
    chosen: set[int] = set()
    marked = [False] * len(cost)
    stack = [g for g in relaxed.goal_ids if cost[g] > 0]
    while stack:
        p = stack.pop()
        if marked[p]:
            continue
        marked[p] = True
        o = achiever[p]
        if o < 0:
            continue
        chosen.add(o)
        stack.extend(q for q in ops[o].pre if cost[q] > 0 and not marked[q])
    actions = {ops[o].action for o in chosen}
    helpful = sorted(relaxed.actions[ops[o].action] for o in chosen if all(cost[q] == 0 for q in ops[o].pre))
    return float(len(actions)), helpful, chosen


def _assert_same_along_walks(sim: Simulator, walks: int = 2, steps: int = 25, seed: int = 0) -> int:
    """The trimmed and untrimmed relaxations agree with the reference on random walks; the states compared."""
    rng, compared = random.Random(seed), 0
    for relaxed in (RelaxedTask(sim), RelaxedTask(sim, trim=False)):
        for _ in range(walks):
            state = sim.initial_state
            for _ in range(steps):
                assert relaxed.evaluate(state) == reference_evaluate(relaxed, state)
                cost, achiever = relaxed._h_add(state)
                want_cost, want_achiever = reference_h_add(relaxed, state)
                assert [INF if c >= UNREACHED else float(c) for c in cost] == want_cost
                assert achiever == want_achiever
                compared += 1
                actions = sim.applicable(state)
                if not actions:
                    break
                state = sim.apply(state, rng.choice(actions), check=False)
    return compared


@pytest.mark.parametrize("domain", DOMAINS)
def test_every_bundled_example_evaluates_as_the_reference(domain: str) -> None:
    for problem in sorted((domains_dir() / domain / "examples").glob("*.pddl"))[:3]:
        assert _assert_same_along_walks(Simulator(load_task(domain_path(domain), problem))) > 0


@pytest.mark.parametrize("domain", [d for d in DOMAINS if (dpgc_dir() / f"{d}.json").is_file()])
def test_drawn_problems_evaluate_as_the_reference(domain: str) -> None:
    config = json.loads((dpgc_dir() / f"{domain}.json").read_text())
    domain_text = domain_path(domain).read_text()
    for problem in generate_problems(domain_path(domain), scaled_sizes(config, 2.0), 1, seed=21):
        _assert_same_along_walks(Simulator(parse_task(domain_text, problem.text, cache=False)), walks=1, seed=3)


def test_dead_ends_and_states_beyond_the_trimmed_lists_evaluate_as_the_reference() -> None:
    task = load_task(domain_path("logistics"), domains_dir() / "logistics" / "examples" / "problem_00001.pddl")
    sim = Simulator(task)
    relaxed = RelaxedTask(sim)
    moved = {("at", "plane1", "loc1"), ("at", "pkg3", "loc4")}
    beyond = State(set(sim.initial_state) - moved | {("at", "plane1", "loc2"), ("in", "pkg3", "plane1")})
    assert relaxed.evaluate(beyond) == reference_evaluate(relaxed, beyond)
    stranded = State(a for a in sim.initial_state if a[0] != "at" or not a[1].startswith("truck"))  # no trucks
    assert relaxed.evaluate(stranded) == reference_evaluate(relaxed, stranded)


class _ReferenceRelaxedTask(RelaxedTask):
    """h_FF by the reference above, for the search to run on (the search reads :meth:`RelaxedTask.evaluate_plan`
    on these small tasks, :data:`~gideon_cd.planners.relaxed.ARRAY_MIN_OPS` operators and more: tests/planners/
    test_array_ff.py)."""

    def evaluate_plan(self, state):
        return reference_evaluate_plan(self, state)


def reference_eliminate(sim: Simulator, plan: list[GroundAction]) -> list[GroundAction]:
    """Action elimination as before 2026-12-24: each candidate replayed whole from the initial state."""

    def reaches_goal(candidate: list[GroundAction]) -> bool:
        state = sim.initial_state
        for action in candidate:
            if not sim.is_applicable(state, action):
                return False
            state = sim.apply(state, action)
        return sim.goal_reached(state)

    i = 0
    while i < len(plan):
        candidate = plan[:i] + plan[i + 1 :]
        if reaches_goal(candidate):
            plan = candidate
        else:
            i += 1
    return plan


def _fixed_problems(drawn: bool = True) -> list[Simulator]:
    """Bundled examples, and with ``drawn`` problems drawn at twice the training size, one a domain."""
    sims = []
    for domain in ("blocksworld", "ferry", "gripper", "logistics", "miconic"):
        example = domains_dir() / domain / "examples" / "problem_00001.pddl"
        sims.append(Simulator(load_task(domain_path(domain), example)))
        if not drawn:
            continue
        config = json.loads((dpgc_dir() / f"{domain}.json").read_text())
        for problem in generate_problems(domain_path(domain), scaled_sizes(config, 2.0), 1, seed=37):
            sims.append(Simulator(parse_task(domain_path(domain).read_text(), problem.text, cache=False)))
    return sims


@pytest.mark.parametrize("weight", [None, 1.0])
def test_the_builtin_search_and_elimination_find_the_reference_plans(weight: float | None) -> None:
    for sim in _fixed_problems(drawn=weight is None):  # g + h on the drawn ones takes minutes
        stats: dict = {}
        found = search_from(sim, relaxed=RelaxedTask(sim), weight=weight, stats=stats)
        want = search_from(sim, relaxed=_ReferenceRelaxedTask(sim), weight=weight)
        assert found == want and stats["evaluated"] > 0
        assert eliminate_actions(sim, found) == reference_eliminate(sim, want)


def _walks_then_searches() -> list[tuple[Simulator, list[GroundAction]]]:
    """A random walk on each of six fixed problems, then the search's plan from where it ends: valid plans with
    much to drop."""
    rng, found = random.Random(4), []
    for sim in _fixed_problems()[:6]:
        state, walk = sim.initial_state, []
        for _ in range(15):
            action = rng.choice(sim.applicable(state))
            walk.append(action)
            state = sim.apply(state, action)
        found.append((sim, walk + search_from(sim, state, relaxed=RelaxedTask(sim))))
    return found


def test_elimination_of_walks_with_detours_drops_what_the_reference_drops() -> None:
    dropped = 0
    for sim, plan in _walks_then_searches():
        shortened = eliminate_actions(sim, plan)
        assert shortened == reference_eliminate(sim, plan)
        dropped += len(plan) - len(shortened)
    assert dropped > 0


def test_elimination_past_the_deadline_returns_the_plan_as_it_is() -> None:
    checked = 0
    for sim, plan in _walks_then_searches():
        if len(eliminate_actions(sim, plan)) < len(plan):  # on a simulator whose budget has run out: nothing dropped
            sim.budget = Budget.starting(time.monotonic() - 10, time_limit=1)
            assert eliminate_actions(sim, plan) == plan
            checked += 1
    assert checked


def test_a_timed_out_search_reports_what_it_evaluated() -> None:
    config = json.loads((dpgc_dir() / "blocksworld.json").read_text())
    problem = next(generate_problems(domain_path("blocksworld"), scaled_sizes(config, 5.0), 1, seed=8))
    task = parse_task(domain_path("blocksworld").read_text(), problem.text, cache=False)
    result = get_planner("builtin", weight=None).solve(task, time_limit=2.0)
    assert result.status == "timeout"
    assert result.stats["evaluated"] >= 1 and result.stats["expanded"] <= result.stats["evaluated"]
