"""The default plan's second part: where the model's state-mode walk ends short of the goal, a search plans on.

The model writes greedily in state mode, its first action streamed at once. A walk that ends without
the goal (its step limit, a dead end, its share of the time limit: :data:`WALK_SHARE`, or
:data:`STALL_STEPS` steps without a better h_FF, or detours past :func:`detour_factor`, or a pace too
slow to reach the goal in its share: :class:`Progress`; a walk on pace to reach it within the whole limit
goes on past its share and past ``max_steps``: :meth:`Progress.on_pace`) hands the time left to the
builtin lazy best-first h_FF search with helpful actions
(:func:`gideon_cd.planners.builtin.search_from`), from the state the walk reached: the steps already
streamed stay a valid prefix and the search's steps come after them, all executable by construction,
shortened before they stream (:func:`_shortened_suffix`).
Where ``restart_search`` is on (by default where the caller gets the plan whole: ``plan()``, ``plan_many()``,
a JSON ``/v1/plan``), a second search from the initial state takes turns with that one while it is stalled
and takes over where its state is a dead end, and a weighted third joins them once the second stalls too
(:func:`gideon_cd.planners.builtin.search_either`). The result
says which part found the plan (:class:`~gideon_cd.lm.results.FoundBy`) and how many of its actions the
search added (``search_steps``). Free, grammar and search modes never fall back: they measure the model unaided.
``PlanOptions(fallback=None)`` plans as before.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, replace

from gideon_cd.decoding.modes import Mode
from gideon_cd.errors import LimitError, WorkStopped
from gideon_cd.lm.context import PlanContext
from gideon_cd.lm.options import PlanOptions
from gideon_cd.lm.results import FoundBy, PlannedStep, PlanResult, Status
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.shorten import shortened_to_the_end
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.state import State
from gideon_cd.pddl.validate import replay
from gideon_cd.planners.base import PlanFailure
from gideon_cd.planners.builtin import search_either, search_from
from gideon_cd.planners.helpful import evaluation, relaxed_task
from gideon_cd.planners.relaxed import INF

WALK_SHARE = 0.5  # of a time limit, the most the model's walk takes where a fallback search may follow it
DETOUR_FACTOR = 2.0  # a walk whose steps and h_FF left pass this times its first h_FF hands over: FF's relaxed
# plan can be half a good plan's length (relaxed, blocksworld's hand stays empty after a pick-up, so no block is
# ever put down), so below 2 the rule would end walks that are on a good plan; the most detour_factor gives
DETOUR_MARGIN = 1.25  # detour_factor: a domain's recorded plan-over-h_FF ratio times this
DETOUR_MIN = 1.25  # the least detour_factor gives
STALL_STEPS = 25  # steps without a new best h_FF after which a walk that a search may follow hands over
RESERVE_SHARE = 0.1  # of a time limit, kept past a walk's share for its shortening and checks (Progress.on_pace)
PACE_MIN_STEPS = 2  # steps after the first before the walk's pace is judged (the first grounds and names the task)
_HANDED_OVER = (Status.STEP_LIMIT, Status.DEAD_END, Status.TIMEOUT, Status.STALLED)  # the search may follow these


def falls_back(options: PlanOptions, mode: Mode) -> bool:
    """Whether a plan in ``mode`` with ``options`` hands a walk that ends short of the goal to a search."""
    return mode == Mode.STATE and options.fallback is not None


def walk_time_limit(options: PlanOptions, mode: Mode) -> float | None:
    """The seconds the model's walk may take: the whole time limit, or :data:`WALK_SHARE` of it where a search
    may follow (so a walk that wanders leaves the search time to find the plan)."""
    if options.time_limit is None or not falls_back(options, mode):
        return options.time_limit
    return options.time_limit * WALK_SHARE


def detour_factor(check: object) -> float:
    """The multiple of a walk's first h_FF past which its steps and h_FF left make it hand over, from one domain's
    recorded length check (``{"ratio": r, ...}``, :func:`gideon_cd.lm.training.length_check`: plans of the
    training data against h_FF): :data:`DETOUR_MARGIN` times the ratio, within :data:`DETOUR_MIN` and
    :data:`DETOUR_FACTOR`; that most where nothing is recorded. At 5x miconic (ratio 1.17, so 1.46) the walk's
    plans were written in 230 actions for 131-133 returned at 2.0, and in 166-168 for 130-132 at 1.46."""
    if not isinstance(check, dict) or not isinstance(check.get("ratio"), int | float) or check["ratio"] <= 0:
        return DETOUR_FACTOR
    return min(DETOUR_FACTOR, max(DETOUR_MIN, DETOUR_MARGIN * float(check["ratio"])))


class Progress:
    """Whether a walk still makes progress: the best h_FF of its states so far, and the steps since it improved.

    Asked only of a model whose prompts evaluate each state anyway (a helpful line: the value is cached,
    :func:`gideon_cd.planners.helpful.evaluation`), so watching costs nothing. ``detour``: the multiple of the
    first h_FF that marks a detour (:func:`detour_factor`; ``None``: :data:`DETOUR_FACTOR`).
    """

    def __init__(self, detour: float | None = None) -> None:
        self.detour = DETOUR_FACTOR if detour is None else detour
        self.best, self.since = INF, 0
        self.first: float | None = None  # h_FF of the walk's first state
        self.steps = -1  # the walk's actions so far (states taken, less the first)

    def stalled(self, sim: Simulator, state: State, pace: Pace | None = None) -> bool:
        """Take the walk's new ``state`` (its first included): whether :data:`STALL_STEPS` steps have gone by
        without a new best h_FF; or its length so far and the h_FF left come to more than
        ``detour`` times the first state's h_FF (the walk's detours would make the plan as written
        long, which the search's shortened steps would not); or (``pace`` given) the walk is too slow to end
        in its time: at the seconds its steps have taken each, the h_FF steps left would outlast the walk's
        time left, so the search gets that time instead (at 10x blocksworld a step of the walk took about
        1 s, at 10x logistics 15 s, where the search expands hundreds of states a second)."""
        h, _ = evaluation(sim, state)
        self.steps += 1
        self.first = h if self.first is None else self.first
        self.best, self.since = (h, 0) if h < self.best else (self.best, self.since + 1)
        if self.since >= STALL_STEPS or self.steps + h > self.detour * self.first:
            return True
        if pace is None or pace.steps < PACE_MIN_STEPS or h == INF:
            return False
        return h * pace.elapsed_s / pace.steps > pace.left_s and not self.on_pace(pace)

    def on_pace(self, pace: Pace) -> bool:
        """Whether the walk would reach the goal within the whole time limit less :data:`RESERVE_SHARE` of it, at
        its seconds a step and the steps its h_FF has fallen at so far (spanner's relaxed plan picks up one spanner
        for every nut, so its h_FF falls one for about 1.8 steps): such a walk may go on past its share. At 20x
        spanner (the search finds no plan there, nor does lama-first) it was at 104 ms a step, and its share would
        have ended it 150 steps short of the goal."""
        if pace.whole_left_s is None or pace.steps < PACE_MIN_STEPS or self.first is None or self.best == INF:
            return False
        fallen = self.first - self.best
        per_unit = self.steps / fallen if fallen > 0 else INF  # steps a unit of h_FF has taken so far
        steps_left = self.best * max(1.0, per_unit)
        reserve = RESERVE_SHARE * (pace.limit_s or 0.0)
        return steps_left * pace.elapsed_s / pace.steps <= pace.whole_left_s - reserve


@dataclass(frozen=True)
class Pace:
    """How fast a walk goes: steps taken after its first, the seconds they took, seconds of its share left, and
    seconds of the whole time limit left, and that limit (``None``: none)."""

    steps: int
    elapsed_s: float
    left_s: float
    whole_left_s: float | None = None
    limit_s: float | None = None


def hands_over(context: PlanContext, walk: PlanResult) -> bool:
    """Whether ``walk`` (the model's result) goes on to the search: short of the goal, a valid prefix, time left."""
    return (
        falls_back(context.options, context.mode)
        and walk.status in _HANDED_OVER
        and walk.report.failure is None
        and walk.report.final_state is not None
        and context.sim.budget.exhausted() is None
    )


@dataclass(frozen=True)
class _Searched:
    actions: list[GroundAction] | None  # the plan from the state searched from; None: none found
    status: Status | None = None  # why none was found (None: keep the walk's)
    exhausted: bool = False  # every state reachable from there was searched: a dead end
    from_initial: bool = False  # the plan starts at the initial state, not where the walk ended


def planned_on(
    sim: Simulator, walk: PlanResult, initial: State, start: float, *, restart: bool
) -> Iterator[PlannedStep | PlanResult]:
    """The search's steps (numbered after the walk's), then the walk's result completed by the search.

    ``sim`` is the task's (its budget the plan's), ``initial`` the state the plan started from and
    ``start`` its clock (a :func:`time.monotonic` value). ``restart``: a search from ``initial`` joins the
    one from the walk's end while that one stalls (the caller keeps only the result); where it finds the
    plan first, the walk is dropped and no steps are yielded for that plan. The result's ``text`` is the
    plan as written (the model's lines, then a line per action the search added, as a strict reader of the
    text expects); it is not shortened (the caller does that).
    """
    prefix = list(walk.actions)
    found = _search(sim, walk.report.final_state, initial if prefix and restart else None)
    restarted = found.from_initial
    prefix = [] if restarted else prefix
    settled = 0
    if found.actions is not None and not restarted:  # not streamed yet: shortened before it is
        actions, converged = _shortened_suffix(sim, walk.report.final_state, found.actions)
        found, settled = replace(found, actions=actions), len(actions) if converged else 0
    if found.actions is None:
        status = found.status or walk.status
        if found.exhausted and not prefix:  # a restarted plan has no prefix
            status = Status.UNSOLVABLE  # every state reachable from the start searched
        yield replace(walk, status=status, total_time_s=time.monotonic() - start, search_steps=0)
        return
    elapsed = time.monotonic() - start
    if not restarted:
        for i, action in enumerate(found.actions):
            yield PlannedStep(len(prefix) + i, action, elapsed)
    actions = prefix + found.actions
    report = replay(sim, actions, initial)
    times = list(walk.action_times_s)[: len(prefix)] + [elapsed] * len(found.actions)
    written = walk.text if prefix else ""  # the plan as written, line by line: the model's lines, then the search's
    written += "\n" if written and not written.endswith("\n") else ""
    yield replace(
        walk,
        actions=actions,
        text=written + "".join(f"{action}\n" for action in found.actions),
        status=Status.SOLVED if report.valid else Status.INVALID,
        report=report,
        time_to_first_action_s=times[0] if times else None,
        total_time_s=elapsed,
        action_times_s=times,
        found_by=(FoundBy.MODEL_AND_SEARCH if prefix else FoundBy.SEARCH) if report.valid else None,
        search_steps=len(found.actions),
        settled_steps=settled,
    )


def _shortened_suffix(sim: Simulator, state: State, actions: list[GroundAction]) -> tuple[list[GroundAction], bool]:
    """The search's ``actions`` from ``state`` shortened (:func:`~gideon_cd.pddl.shorten.shortened_to_the_end`, in
    the plan's time left), and whether that ran to its end (so it could shorten them no further, and the plan's
    own shortening need not try them again).

    Its steps are not streamed yet, so what the caller sees written is the shorter plan: a greedy h_FF
    search's plans carry detours (1.6x lama-first's at 2x blocksworld, written as they are)."""
    steps, converged = shortened_to_the_end(sim, actions, state)
    return [action for action, _ in steps], converged


def _search(sim: Simulator, state: State, initial: State | None) -> _Searched:
    """The builtin greedy h_FF search from ``state`` until the plan's deadline (``sim.budget``); with ``initial``,
    by turns with searches from there once the first stalls (:func:`~gideon_cd.planners.builtin.search_either`)."""
    try:
        relaxed = relaxed_task(sim)  # the prompts' own relaxation where the plan's simulator is the task's
        deadline = sim.budget.deadline
        if initial is None:
            return _Searched(search_from(sim, state, relaxed=relaxed, weight=None, deadline=deadline))
        actions, from_initial = search_either(sim, state, initial, relaxed=relaxed, deadline=deadline)
        return _Searched(actions, from_initial=from_initial)
    except PlanFailure as failure:
        if failure.status == "unsolvable":  # with ``initial``: exhausted from there, so no plan at all
            return _Searched(None, Status.DEAD_END, exhausted=True, from_initial=initial is not None)
        return _Searched(None, Status.TIMEOUT if failure.status == "timeout" else None)
    except WorkStopped as exc:  # out of time or cancelled inside h_FF
        return _Searched(None, Status(exc.status))
    except LimitError:  # too large to ground for the search: the walk's result stands
        return _Searched(None)
