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
import math
import os
import time
from collections.abc import Generator, Iterator
from typing import NamedTuple

import psutil

from gideon_cd.errors import LimitError, TimeLimitReached
from gideon_cd.pddl.budget import Budget
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.simulator import Simulator, State
from gideon_cd.pddl.task import Task
from gideon_cd.planners.base import DEFAULT_MEMORY_LIMIT_MB, PlanFailure, Planner
from gideon_cd.planners.grounded import successors_for
from gideon_cd.planners.relaxed import INF, RelaxedTask

_BOOST = 1000
_CHECK_EVERY = 256
SEARCH_STALL = 2048  # expansions without a new best h_FF after which search_either's second search gets turns
RESTART_WEIGHT = 3.0  # search_either's third search: g + w h from the initial state
_YIELD_EVERY = 64  # expansions between a search's turns where two run by turns (search_either)
LOOKAHEAD_TRIAL = 50  # lookahead ends evaluated before _LookaheadRecord judges
LOOKAHEAD_MIN_SHARE = 0.05  # of them that must come out closer for it to go on (floortile 0.1-0.5 %, blocksworld 9 %)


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
        sim = Simulator(task, budget=Budget.starting(time.monotonic(), time_limit))  # grounding and h_FF stop too
        try:
            relaxed = RelaxedTask(sim, self.conditional)
            steps = _lazy_steps(sim, relaxed, self.weight, deadline, memory_limit_mb, stats, sim.initial_state)
            plan = _finished(steps)
        except TimeLimitReached as exc:
            raise PlanFailure("timeout", f"no plan within the time limit ({exc})") from None
        except LimitError as exc:  # too large to ground within the default grounding limit
            raise PlanFailure("memory", exc.message) from None
        stats["found_length"] = len(plan)
        if self.eliminate:
            plan = eliminate_actions(sim, plan)
        return plan


class _Node(NamedTuple):
    state: State | None  # None: a lookahead's step on the way (see _push_lookahead)
    parent: int  # index of the parent node, -1 for the root
    action: GroundAction | None  # the action from the parent
    g: int  # steps from the root


class _Budget:
    """The search's time and memory limits; :meth:`check` raises :class:`PlanFailure` past either."""

    def __init__(self, deadline: float, memory_limit_mb: int) -> None:
        self.deadline = deadline
        self.limit = memory_limit_mb * 1024 * 1024
        self.process = psutil.Process(os.getpid())
        self.base_rss = self.process.memory_info().rss
        self.memory_limit_mb = memory_limit_mb

    def check(self, expanded: int) -> None:
        if time.perf_counter() > self.deadline:
            raise PlanFailure("timeout", f"no plan within the time limit ({expanded} expansions)")
        if expanded % _CHECK_EVERY == 0 and self.process.memory_info().rss - self.base_rss > self.limit:
            raise PlanFailure("memory", f"search exceeded {self.memory_limit_mb} MB ({expanded} expansions)")


def _finished(steps: Generator[int, None, list[GroundAction]]) -> list[GroundAction]:
    """Run a search of :func:`_lazy_steps` to its end, without turns: its plan, or its :class:`PlanFailure`."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


def _lazy_steps(
    sim: Simulator,
    relaxed: RelaxedTask,
    weight: float | None,
    deadline: float,
    memory_limit_mb: int,
    stats: dict,
    start: State,
) -> Generator[int, None, list[GroundAction]]:
    """Lazy best-first search from ``start``: priority h (greedy) or g + weight * h, both with the parent's h.
    Every :data:`_YIELD_EVERY` expansions it yields how many have gone by since its last new best h (so that a
    caller may run two searches by turns: :func:`search_either`); it returns the plan or raises :class:`PlanFailure`.

    Preferred successors (the relaxed plan's helpful actions) get their own queue, popped every other step
    and in a row of ``_BOOST`` after each new best h; greedy, the lookahead state (STRIPS tasks) goes first.
    """
    budget = _Budget(deadline, memory_limit_mb)
    moves = successors_for(sim, relaxed, start)
    root = moves.searched(start)
    counter = itertools.count()
    nodes: list[_Node] = []
    regular: list = [(0.0, 0, next(counter), -1, None)]  # (key, rank, insertion, parent node, action)
    preferred: list = []
    closed: set[State] = set()
    best_h, boost, expanded, evaluated, improved, looked = INF, 0, 0, 0, 0, _LookaheadRecord()  # improved: at expanded
    try:  # the counts are kept however the search ends (a timeout too: evaluations a second)
        while regular or preferred:
            queue = preferred if preferred and (boost > 0 or expanded % 2 == 0 or not regular) else regular
            queued_key, rank, _, parent, action = heapq.heappop(queue)
            boost = max(0, boost - 1) if queue is preferred else boost
            # the action came from applicable(parent state): no need to test it again
            state = root if parent < 0 else moves.apply(nodes[parent].state, action)
            if state in closed:
                continue
            closed.add(state)
            nodes.append(_Node(state, parent, action, 0 if parent < 0 else nodes[parent].g + 1))
            if moves.goal_reached(state):
                return _path(nodes, len(nodes) - 1)
            h, helpful, relaxed_plan = relaxed.search_evaluate(state)
            evaluated += 1
            if rank < 0:  # a lookahead's end: did it get closer than the state it started from?
                looked.record(h < queued_key)
            if h == INF:
                continue
            if h < best_h:
                best_h, boost, improved = h, boost + _BOOST, expanded
            expanded += 1
            key = h if weight is None else nodes[-1].g + 1 + weight * h
            ranks = moves.ranks(relaxed, helpful, relaxed_plan)  # the helpful successors' order among themselves
            _push_successors(regular, preferred, counter, (key, len(nodes) - 1), moves.applicable(state), ranks)
            if weight is None and looked.worth_it():
                _push_lookahead(nodes, preferred, key, next(counter), moves.lookahead(relaxed, state, relaxed_plan))
            budget.check(expanded)
            if expanded % _YIELD_EVERY == 0:
                yield expanded - improved
        raise PlanFailure("unsolvable", f"search space exhausted after {expanded} expansions")
    finally:
        stats.update(expanded=expanded, evaluated=evaluated, lookahead=looked.counts())


def _push_successors(
    regular: list, preferred: list, counter: Iterator[int], at: tuple[float, int], actions: list, ranks: dict
) -> None:
    """Queue each of ``actions`` from the node ``at`` (its key and index) in ``regular``, and those ``ranks`` holds
    (the helpful ones, in their order) in ``preferred`` too, ties broken by insertion."""
    key, here = at
    for succ in actions:
        n = next(counter)
        heapq.heappush(regular, (key, 0, n, here, succ))
        if succ in ranks:
            heapq.heappush(preferred, (key, ranks[succ], n, here, succ))


class _LookaheadRecord:
    """How often the lookahead's end states came out closer to the goal (lower h_FF) than the states they started
    from, and whether to go on looking ahead: yes for the first :data:`LOOKAHEAD_TRIAL`, then while at least
    :data:`LOOKAHEAD_MIN_SHARE` of them did. On floortile few do (a painted tile blocks the way), and the
    lookahead's steps cost more than the search it saves; on ferry, transport and childsnack most do."""

    def __init__(self) -> None:
        self.tried = self.closer = 0

    def record(self, closer: bool) -> None:
        self.tried += 1
        self.closer += closer

    def worth_it(self) -> bool:
        return self.tried < LOOKAHEAD_TRIAL or self.closer >= LOOKAHEAD_MIN_SHARE * self.tried

    def counts(self) -> dict[str, int]:
        return {"ends": self.tried, "closer": self.closer}


def _push_lookahead(
    nodes: list[_Node], preferred: list, key: float, insertion: int, steps: list[tuple[GroundAction, State]]
) -> None:
    """Queue the state the relaxed plan's lookahead (``steps``, from the node last added) ends in, ahead of the
    preferred successors of the same ``key``; the steps on the way become nodes, neither closed nor expanded, which
    keep no state but the last (the one the queued action applies to): on floortile two thirds of a search's
    memory were the lookahead's states on the way, which nothing reads again."""
    if len(steps) < 2:  # one step is a successor, queued already
        return
    parent, last = len(nodes) - 1, len(steps) - 2  # steps[last]'s state is the one the queued action applies to
    for i, (action, state) in enumerate(steps[:-1]):
        nodes.append(_Node(state if i == last else None, parent, action, nodes[parent].g + 1))
        parent = len(nodes) - 1
    heapq.heappush(preferred, (key, -1, insertion, parent, steps[-1][0]))


def search_from(
    sim: Simulator,
    start: State | None = None,
    *,
    relaxed: RelaxedTask | None = None,
    weight: float | None = None,
    deadline: float | None = None,
    memory_limit_mb: int = DEFAULT_MEMORY_LIMIT_MB,
    stats: dict | None = None,
) -> list[GroundAction]:
    """The builtin search on ``sim`` from ``start`` (``None``: its initial state): a plan from there to the goal.

    For a caller that already holds a simulator and a state (the model's walk, handed over to the search where it
    ends: :mod:`gideon_cd.lm.fallback`). ``relaxed``: ``sim``'s relaxation if the caller has one (else built here);
    ``weight`` as :class:`BuiltinPlanner`'s (``None``: pure greedy); ``deadline``: a :func:`time.monotonic` value
    (``None``: none); ``sim.budget`` bounds its h_FF too (a :class:`~gideon_cd.errors.WorkStopped` comes through).
    No action elimination. Raises :class:`PlanFailure` (``timeout``, ``memory``, ``unsolvable``).
    """
    relaxed = RelaxedTask(sim) if relaxed is None else relaxed
    found = {} if stats is None else stats
    start = sim.initial_state if start is None else start
    return _finished(_lazy_steps(sim, relaxed, weight, _perf_deadline(deadline), memory_limit_mb, found, start))


def _perf_deadline(deadline: float | None) -> float:
    """A :func:`time.monotonic` ``deadline`` (``None``: none) on :func:`time.perf_counter`'s clock, the search's."""
    return time.perf_counter() + (math.inf if deadline is None else deadline - time.monotonic())


def search_either(
    sim: Simulator,
    start: State,
    initial: State,
    *,
    relaxed: RelaxedTask | None = None,
    deadline: float | None = None,
    memory_limit_mb: int = DEFAULT_MEMORY_LIMIT_MB,
    stall: int = SEARCH_STALL,
) -> tuple[list[GroundAction], bool]:
    """The builtin greedy search from ``start`` (where a model's walk ended) and, from the time it goes ``stall``
    expansions without a new best h_FF, others from ``initial`` by turns with it while it stays stalled: the first
    plan any finds, and whether it came from ``initial`` (not from ``start``).

    A walk can lead into a dead end that h_FF does not see, where the search from its end never finishes (sokoban:
    a box pushed into a corridor) or finishes after all the time left; LAMA's answer to one misleading heuristic is
    several queues by turns. Here the second is greedy from ``initial``; once it stalls too, a third from there,
    ordered by g + :data:`RESTART_WEIGHT` h, gets out of plateaus that hold greedy search (sokoban), and takes the
    turns of the one from ``start``, which has stalled longest: the second's share stays what it was, half, or all
    where ``start`` is a proved dead end (childsnack p86 of the IPC training problems, where ``start`` is one and
    the second's plan took 42 s, went past 60 s with a third or a half of the turns). ``initial`` exhausted means no
    plan exists.
    Arguments as :func:`search_from`'s; raises :class:`PlanFailure` (``timeout``, ``memory``, ``unsolvable``).
    """
    relaxed = RelaxedTask(sim) if relaxed is None else relaxed
    end = _perf_deadline(deadline)
    chain = [(start, None), (initial, None), (initial, RESTART_WEIGHT)]  # (from, weight), started in this order
    searches: dict[int, Generator[int, None, list[GroundAction]]] = {}  # started and not exhausted, by place
    stalled: dict[int, bool] = {}  # per started search, after its last turn: ``stall`` expansions without progress?
    turn = 0
    while True:
        if turn not in stalled:  # the next in the chain starts; the weighted one in the place of the first
            begin, weight = chain[turn]
            searches[turn] = _lazy_steps(sim, relaxed, weight, end, memory_limit_mb, {}, begin)
            if weight is not None:
                del searches[0]  # _next_turn starts it only while the first is there
        try:
            stalled[turn] = next(searches[turn]) >= stall
        except StopIteration as done:
            return done.value, turn > 0
        except PlanFailure as failure:
            if failure.status != "unsolvable" or turn > 0:
                raise
            del searches[turn]  # a dead end at start: the searches from initial alone from here
            stalled[turn] = True
        turn = _next_turn(turn, searches, stalled, len(chain))


def _next_turn(turn: int, searches: dict, stalled: dict[int, bool], chained: int) -> int:
    """Which of :func:`search_either`'s searches takes the next turn: the one from ``start`` alone while it makes
    progress; once it stalls, those still in ``searches`` by turns, and the next of the ``chained`` once the last
    one started has stalled too, where it takes the place of the one from ``start`` (not where that is gone, a
    dead end proved: the second keeps every turn then)."""
    if 0 in searches and not stalled[0]:
        return 0
    started = len(stalled)
    if stalled[started - 1] and started < chained and (started < 2 or 0 in searches):
        return started
    later = [k for k in sorted(searches) if k > turn]
    return later[0] if later else min(searches)


def _path(nodes: list[_Node], node: int) -> list[GroundAction]:
    plan = []
    while node >= 0:
        if nodes[node].action is not None:
            plan.append(nodes[node].action)
        node = nodes[node].parent
    return plan[::-1]


def eliminate_actions(sim: Simulator, plan: list[GroundAction]) -> list[GroundAction]:
    """Drop single actions, first to last, as long as the remaining plan still reaches the goal.

    ``plan`` must be valid. Each try replays only the actions after the dropped one, from the state
    before it (the prefix is the same), and stops early where its state meets the plan's own again:
    from there the rest of the plan reaches the goal as it did. The plan is the one that replaying
    every candidate whole from the initial state gives. Once ``sim.budget`` runs out (the planner's time
    limit) it returns the plan as shortened so far, as valid as the one it was given.
    """
    states = [sim.initial_state]  # states[k]: the state after plan[:k]
    for action in plan:
        states.append(sim.apply(states[-1], action, check=False))
    i = 0
    while i < len(plan) and sim.budget.exhausted() is None:  # past the deadline: the plan as shortened so far
        replayed = _without(sim, plan, states, i)
        if replayed is None:
            i += 1
        else:
            plan, states = plan[:i] + plan[i + 1 :], states[: i + 1] + replayed
    return plan


def _without(sim: Simulator, plan: list[GroundAction], states: list[State], i: int) -> list[State] | None:
    """The states after ``plan[i + 1:]`` from ``states[i]`` (``plan`` without action ``i``), completed with the
    plan's own once they meet them, if that reaches the goal; else ``None``."""
    state, replayed = states[i], []
    for j in range(i + 1, len(plan)):
        action = plan[j]
        if not sim.is_applicable(state, action):
            return None
        state = sim.apply(state, action, check=False)
        replayed.append(state)
        if state == states[j + 1]:  # the same state before the same rest of the plan
            return replayed + states[j + 2 :]
    return replayed if sim.goal_reached(state) else None
