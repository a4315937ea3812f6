"""FF's helpful actions in a state, and the rule that prunes a step's choice to them.

The helpful actions of a state are the applicable actions that start its relaxed
plan (:class:`gideon_cd.planners.relaxed.RelaxedTask`); ranked, each carries the
change in h_FF it makes. The prompts write them as a ``helpful:`` line
(:mod:`gideon_cd.lm.prompts`), state mode prunes a model's choice to them, and the
no-model walk (:mod:`gideon_cd.planners.random_policy`) prunes its own the same way,
through :func:`allowed_actions`: the one rule for what a step may take.

h_FF values are kept per simulator for its recent states (:data:`EVALUATIONS_KEPT`),
and the last ranked line too, so a plan loop that prompts with a state's line and then
prunes to it evaluates the state once.
"""

from __future__ import annotations

import weakref
from collections import OrderedDict
from collections.abc import Container, Mapping
from typing import Any

from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.state import State
from gideon_cd.planners.relaxed import RelaxedTask

EVALUATIONS_KEPT = 256  # states whose h_FF each simulator keeps (a plan's neighbouring steps share most)

_RELAXED: weakref.WeakKeyDictionary[Any, RelaxedTask] = weakref.WeakKeyDictionary()  # a simulator's RelaxedTask
_LAST_RANKED: weakref.WeakKeyDictionary[Any, Any] = weakref.WeakKeyDictionary()  # a simulator's last ranked line
_EVALUATIONS: weakref.WeakKeyDictionary[Any, OrderedDict] = weakref.WeakKeyDictionary()  # a simulator's recent h_FF


def allowed_actions(
    successors: Mapping[GroundAction, State],
    visits: Mapping[State, int],
    avoid_loops: bool = True,
    preferred: Container[GroundAction] = (),
) -> list[GroundAction]:
    """The actions the state constraint allows next, of ``successors`` (applicable action -> its state), in order.

    Loop avoidance keeps the actions whose state has been visited least often (``visits``: state -> times
    on the plan so far; absent is never): those to a new state while there is one, else, rather than
    circling through one visited state, the least visited (node counting, as in real-time search: in a
    finite space whose actions can be undone it reaches every state, so a long enough plan reaches the
    goal). Then helpful-action pruning keeps those in ``preferred`` unless none of them is left. The one
    rule for the constraint's tries (:mod:`gideon_cd.decoding.plan_tree`) and the no-model walk
    (:mod:`gideon_cd.planners.random_policy`).
    """
    allowed = list(successors)
    if avoid_loops and allowed:
        counts = [visits.get(successors[a], 0) for a in allowed]
        least = min(counts)
        allowed = [a for a, n in zip(allowed, counts, strict=True) if n == least]
    if preferred:
        allowed = [a for a in allowed if a in preferred] or allowed
    return allowed


def helpful_set(sim: Simulator, state: State) -> frozenset[GroundAction]:
    """The actions helpful-action pruning keeps in ``state``: FF's helpful actions that apply there.

    The whole helpful line, whatever each action's change in h_FF, also where a prompt shows
    only the lowest-change ones. (Pruned to the lowest-change ones, the bundled model solved 1
    of 20 blocksworld problems at 2x and 3x; to the whole line, 14; see
    :class:`gideon_cd.decoding.plan_tree.PlanTree`'s ``preferred``.)
    """
    last = _LAST_RANKED.get(sim)
    if last is not None and last[0] == state:
        return frozenset(a for _, a in last[1])
    return frozenset(applicable_helpful(sim, state))


def applicable_helpful(sim: Simulator, state: State) -> list[GroundAction]:
    """FF's helpful actions in ``state`` that apply there (a relaxed plan ignores negative preconditions).

    Empty where the relaxed goal is unreachable (a dead end).
    """
    return [a for a in evaluation(sim, state)[1] if sim.is_applicable(state, a)]


def ranked_helpful(sim: Simulator, state: State, lowest: bool = False) -> list[tuple[float, GroundAction]]:
    """The (change in h_FF, action) pairs of :func:`applicable_helpful` in ``state``, lowest change first, then by name.

    The change is the successor's h_FF less this state's (``INF`` where the successor's relaxed
    goal is unreachable). With ``lowest`` only those of the lowest change are kept. The last
    state's whole line is kept per simulator, so the plan loop that prompts with it and then
    prunes to it (:func:`helpful_set`) computes it once.
    """
    last = _LAST_RANKED.get(sim)
    if last is not None and last[0] == state:
        ranked = last[1]
    else:
        h = evaluation(sim, state)[0]
        after = dict(sim.successors(state))  # the plan's decoding expands this state too: kept by the simulator
        ranked = sorted(
            ((evaluation(sim, after[a])[0] - h, a) for a in applicable_helpful(sim, state)),
            key=lambda pair: (pair[0], str(pair[1])),
        )
        _LAST_RANKED[sim] = (state, ranked)
    if lowest and ranked:
        return [(delta, a) for delta, a in ranked if delta == ranked[0][0]]
    return ranked


def relaxed_task(sim: Simulator) -> RelaxedTask:
    """``sim``'s :class:`~gideon_cd.planners.relaxed.RelaxedTask`, built once per simulator."""
    relaxed = _RELAXED.get(sim)
    if relaxed is None:
        relaxed = _RELAXED[sim] = RelaxedTask(sim)
    return relaxed


def evaluation(sim: Simulator, state: State) -> tuple[float, list[GroundAction]]:
    """h_FF of ``state`` and its helpful actions (:meth:`RelaxedTask.evaluate`), kept for ``sim``'s recent states.

    A step's ranked line evaluates the state and each helpful action's successor, and the
    next steps meet most of those states again (the one chosen, the one undone, the same
    move made in another order): at 3x gripper and ferry 56-66 % of the evaluations were
    repeats. The value is the same either way; only the time differs. It is the search's evaluation
    (:meth:`RelaxedTask.search_evaluate`): on tasks of :data:`~gideon_cd.planners.relaxed.ARRAY_MIN_OPS`
    operators and more (far past the bundled model's training sizes) the compiled form, 10x faster there,
    whose h_FF may differ by a tie; below, :meth:`RelaxedTask.evaluate`'s values exactly.
    """
    kept = _EVALUATIONS.get(sim)
    if kept is None:
        kept = _EVALUATIONS[sim] = OrderedDict()
    found = kept.get(state)
    if found is not None:
        kept.move_to_end(state)
        return found
    h, helpful, _ = relaxed_task(sim).search_evaluate(state)  # on large tasks the array form, as the search's
    found = (h, helpful)
    if EVALUATIONS_KEPT > 0:
        kept[state] = found
        if len(kept) > EVALUATIONS_KEPT:
            kept.popitem(last=False)
    return found
