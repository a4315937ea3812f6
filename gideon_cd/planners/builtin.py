"""``builtin``: lazy best-first search on our own simulator, guided by h_FF.

Lazy (deferred) evaluation as in LAMA: a state is evaluated when it is taken from
the open list, and its successors are queued with the parent's value, so one
h_FF computation covers a whole expansion. Helpful actions (the relaxed plan's
first steps) go into a second, preferred queue that is served first after every
improvement of the best heuristic value seen. Ties break by insertion order, so
the same problem always gives the same plan. The plan found is then shortened by
greedy action elimination (drop an action when the rest still reaches the goal).
"""

from __future__ import annotations

import heapq
import itertools
import os
import time

import psutil

from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.simulator import Simulator, State
from gideon_cd.pddl.task import Task
from gideon_cd.planners.base import PlanFailure, Planner
from gideon_cd.planners.relaxed import INF, RelaxedTask

_BOOST = 1000
_CHECK_EVERY = 256


class BuiltinPlanner(Planner):
    """Lazy best-first search with h_FF and helpful actions.

    ``weight=1.0`` (default) orders by g + h, which on joint_bar gives plans as short as Fast
    Downward's lama-first at a few expansions more; ``weight=None`` is pure greedy (faster, longer
    plans). ``conditional``: which conditional effects the heuristic sees (see :mod:`.relaxed`).
    """

    name = "builtin"

    def __init__(self, conditional: str = "needed", weight: float | None = 1.0, eliminate: bool = True) -> None:
        self.conditional = conditional
        self.weight = weight
        self.eliminate = eliminate

    def _plan(self, task: Task, time_limit: float, memory_limit_mb: int, stats: dict) -> list[GroundAction]:
        deadline = time.perf_counter() + time_limit
        sim = Simulator(task)
        relaxed = RelaxedTask(sim, self.conditional)
        plan = _lazy_search(sim, relaxed, self.weight, deadline, memory_limit_mb, stats)
        stats["found_length"] = len(plan)
        if self.eliminate:
            plan = eliminate_actions(sim, plan)
        return plan


def _lazy_search(
    sim: Simulator, relaxed: RelaxedTask, weight: float | None, deadline: float, memory_limit_mb: int, stats: dict
) -> list[GroundAction]:
    """Lazy best-first search: priority h (greedy) or g + weight * h, both with the parent's h."""
    process = psutil.Process(os.getpid())
    base_rss = process.memory_info().rss
    counter = itertools.count()
    root = sim.initial_state
    # node id -> (state, parent id, action, g)
    nodes: list[tuple[State, int, GroundAction | None, int]] = []
    regular: list = []
    preferred: list = []
    closed: set[State] = set()
    heapq.heappush(regular, (0.0, next(counter), -1, None))
    best_h = INF
    boost = 0
    expanded = evaluated = 0
    while regular or preferred:
        if preferred and (boost > 0 or expanded % 2 == 0 or not regular):
            _, _, parent, action = heapq.heappop(preferred)
            boost = max(0, boost - 1)
        else:
            _, _, parent, action = heapq.heappop(regular)
        state = root if parent < 0 else sim.apply(nodes[parent][0], action)
        if state in closed:
            continue
        closed.add(state)
        node = len(nodes)
        g = 0 if parent < 0 else nodes[parent][3] + 1
        nodes.append((state, parent, action, g))
        if sim.goal_reached(state):
            stats.update(expanded=expanded, evaluated=evaluated)
            return _path(nodes, node)
        h, helpful = relaxed.evaluate(state)
        evaluated += 1
        if h == INF:
            continue
        if h < best_h:
            best_h, boost = h, boost + _BOOST
        expanded += 1
        helpful_set = set(helpful)
        key = h if weight is None else g + 1 + weight * h
        for succ in sim.applicable(state):
            entry = (key, next(counter), node, succ)
            heapq.heappush(regular, entry)
            if succ in helpful_set:
                heapq.heappush(preferred, entry)
        if time.perf_counter() > deadline:
            raise PlanFailure("timeout", f"no plan within the time limit ({expanded} expansions)")
        if expanded % _CHECK_EVERY == 0:
            if process.memory_info().rss - base_rss > memory_limit_mb * 1024 * 1024:
                raise PlanFailure("memory", f"search exceeded {memory_limit_mb} MB ({expanded} expansions)")
    stats.update(expanded=expanded, evaluated=evaluated)
    raise PlanFailure("unsolvable", f"search space exhausted after {expanded} expansions")


def _path(nodes, node: int) -> list[GroundAction]:
    plan = []
    while node >= 0:
        _, parent, action, _ = nodes[node]
        if action is not None:
            plan.append(action)
        node = parent
    return plan[::-1]


def _reaches_goal(sim: Simulator, plan: list[GroundAction]) -> bool:
    state = sim.initial_state
    for action in plan:
        if not sim.is_applicable(state, action):
            return False
        state = sim.apply(state, action)
    return sim.goal_reached(state)


def eliminate_actions(sim: Simulator, plan: list[GroundAction]) -> list[GroundAction]:
    """Drop single actions, first to last, as long as the remaining plan still reaches the goal."""
    i = 0
    while i < len(plan):
        candidate = plan[:i] + plan[i + 1 :]
        if _reaches_goal(sim, candidate):
            plan = candidate
        else:
            i += 1
    return plan
