"""Shorten a valid plan: leave out the actions it does not need, and take one action where it takes a detour.

A step-by-step planner commits to actions before it knows the rest of the plan, so
its plans carry detours: a block put on the table and picked up again, a ferry
sailing to a port where it does nothing on its way to the next. Two rewrites,
repeated until neither shortens the plan:

- **Action elimination** (Nakhost and Müller, 2010): each action in turn is left
  out, the rest replayed from the state before it, skipping every later action
  that no longer applies; the shorter plan is kept when the goal still holds at
  its end.
- **Shortcuts**: from each state on the plan, where one applicable action leads
  to a state the plan reaches later, that action replaces the actions between
  (and a stretch that comes back to a state it left is cut out); this is their
  plan neighbourhood search at depth one, without its graph.

Every step of the result applies in turn and the goal holds at its end, so it
keeps every guarantee the plan had; it is never longer, and the same plan always
gives the same result. It is not optimal: a detour no single action bypasses stays.

It honours the request's time limit and cancellation (``sim.budget``, a
:class:`~gideon_cd.pddl.budget.Budget`): once they run out, or once less time is left
than one replay of the plan took (the caller's check of the result is such a replay),
it returns the plan as shortened so far, which is as valid as every plan it had.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

from gideon_cd.pddl.budget import Budget
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.simulator import Simulator, State

REPLAY_CHECK_EVERY = 32  # replayed steps between two looks at the budget

Step = tuple[GroundAction, int]  # an action, and the position of the written action it stands for


@dataclass(frozen=True)
class _Clock:
    """When shortening stops: ``budget`` runs out, or less than ``reserve_s`` is left before its deadline (one
    replay of the plan: the check of the result that comes after, so the answer is not late; at 20x spanner
    shortening to the deadline made three answers of six 0.1-0.3 s late)."""

    budget: Budget
    reserve_s: float

    def out(self) -> bool:
        if self.budget.exhausted() is not None:
            return True
        return self.budget.deadline is not None and time.monotonic() > self.budget.deadline - self.reserve_s


def shorten_plan(
    sim: Simulator, actions: Sequence[GroundAction], initial_state: State | None = None
) -> list[GroundAction]:
    """``actions`` made shorter where they need not be so long, or as given if they are not a valid plan.

    ``initial_state`` defaults to the problem's. Each round costs one replay of the rest of the plan
    per action tried (less where leaving one out only delays the plan's path) and one successor
    generation per state on the plan. Once ``sim.budget`` runs out (its deadline, its stop event) the
    plan comes as shortened so far.
    """
    return [action for action, _ in shortened_steps(sim, actions, initial_state)]


def shortened_steps(
    sim: Simulator, actions: Sequence[GroundAction], initial_state: State | None = None, settled: int | None = None
) -> list[Step]:
    """:func:`shorten_plan`'s actions, each with the position in ``actions`` (0-based) of the action it
    stands for: itself, or the last of those a shortcut replaces (so a planner can give each its time).

    ``settled``: the actions from that position on are already this shortening's result from the state
    before them (the default plan's search steps, shortened before they streamed). Every end of such a
    plan is that too, from its own first state, so wherever the plan still ends in them (the same actions
    from the same states) no try on them can succeed and none is made: the same result, in the time the
    actions before them take."""
    return shortened_to_the_end(sim, actions, initial_state, settled)[0]


def shortened_to_the_end(
    sim: Simulator, actions: Sequence[GroundAction], initial_state: State | None = None, settled: int | None = None
) -> tuple[list[Step], bool]:
    """:func:`shortened_steps`, and whether it ran to its end (a round that left nothing out) before its time
    did: only then can no try on its result succeed."""
    start = sim.initial_state if initial_state is None else initial_state
    steps = [(action, i) for i, action in enumerate(actions)]
    if sim.budget.exhausted() is not None:  # no time to shorten: not even to replay it (at 20x miconic, 0.5 s)
        return steps, False
    replayed = time.monotonic()
    states = _trajectory(sim, start, actions)  # states[i]: the state before steps[i]
    if states is None or not sim.goal_reached(states[-1]):
        return steps, False
    clock = _Clock(sim.budget, time.monotonic() - replayed)
    tail = [] if settled is None else list(zip(actions[settled:], states[settled:], strict=False))
    while not clock.out():
        length = len(steps)
        _eliminate(sim, steps, states, tail, clock)
        steps, states = _shortcut(sim, steps, states, tail, clock)
        if len(steps) == length:
            return steps, not clock.out()  # a round cut short by the clock leaves nothing out either
    return steps, False


def _trajectory(sim: Simulator, state: State, plan: Sequence[GroundAction]) -> list[State] | None:
    """Every state along ``plan`` from ``state`` (its length plus one), or ``None`` where a step does not apply."""
    states = [state]
    for action in plan:
        if not sim.is_applicable(state, action):
            return None
        state = sim.apply(state, action, check=False)
        states.append(state)
    return states


def _settled_at(steps: list[Step], states: list[State], tail: list[tuple[GroundAction, State]]) -> int:
    """The first position from which ``steps`` end in the last of ``tail``'s steps (an action and the state
    before it: a plan already shortened from its first state), the same actions from the same states."""
    n, m = len(steps), 0
    while m < min(n, len(tail)) and steps[n - 1 - m][0] == tail[-1 - m][0] and states[n - 1 - m] == tail[-1 - m][1]:
        m += 1
    return n - m


def _eliminate(
    sim: Simulator, steps: list[Step], states: list[State], tail: list[tuple[GroundAction, State]], clock: _Clock
) -> None:
    """Greedy action elimination from the first step on, in place, up to the steps ``tail`` settles (until
    ``clock`` runs out)."""
    i, end = 0, _settled_at(steps, states, tail)
    while i < end and not clock.out():
        rest = _replay_skipping(sim, steps, states, i, clock)
        if rest is not None:
            steps[i:] = rest[0]
            states[i + 1 :] = rest[1]
            end = _settled_at(steps, states, tail)
        else:
            i += 1


def _replay_skipping(
    sim: Simulator, steps: list[Step], states: list[State], left_out: int, clock: _Clock
) -> tuple[list[Step], list[State]] | None:
    """The steps after ``steps[left_out]`` from the state before it, without those that no longer apply,
    with the state after each one kept, if the goal holds at its end; else ``None``.

    Once the replay is back on the plan's own path (the state after a step is the one the plan had
    there), the rest is the plan's own and reaches the goal: it is taken as it is, not replayed. Once
    ``clock`` runs out it gives ``None`` (checked every :data:`REPLAY_CHECK_EVERY` steps: a replay of a
    long plan over large states takes a second).
    """
    state = states[left_out]
    rest: list[Step] = []
    after: list[State] = []
    for j in range(left_out + 1, len(steps)):
        if not (j - left_out) % REPLAY_CHECK_EVERY and clock.out():
            return None  # out of time: the plan stays as it is
        action = steps[j][0]
        if sim.is_applicable(state, action):
            state = sim.apply(state, action, check=False)
            rest.append(steps[j])
            after.append(state)
            if state == states[j + 1]:
                return rest + steps[j + 1 :], after + states[j + 2 :]
    return (rest, after) if sim.goal_reached(state) else None


def _shortcut(
    sim: Simulator, steps: list[Step], states: list[State], tail: list[tuple[GroundAction, State]], clock: _Clock
) -> tuple[list[Step], list[State]]:
    """The plan with each stretch that one action bypasses replaced by it, and each loop cut, from the start on
    (the plan as it was, should ``clock`` run out meanwhile); the steps ``tail`` settles as they are."""
    last = {state: i for i, state in enumerate(states)}  # the last position of each state on the plan
    reach = _changes_per_action(sim.task)
    changed = [] if reach is None else [after ^ before for before, after in zip(states, states[1:], strict=False)]
    out, out_states = [], [states[0]]
    i, end = 0, _settled_at(steps, states, tail)
    while i < len(steps):
        if clock.out():
            return steps, states
        if i >= end:
            return out + steps[i:], out_states + states[i + 1 :]
        if last[states[i]] > i:  # the plan comes back here later: what it does in between is a loop
            i = last[states[i]]
            continue
        best, step = i + 1, steps[i]
        if reach is None or _one_action_may_reach_later(changed, i, reach):  # else no successor is a later state
            for action, state in sim.successors(states[i]):  # kept by the simulator: its decoding expanded most
                later = last.get(state, -1)
                if later > best:
                    best, step = later, (action, steps[later - 1][1])
        out.append(step)
        out_states.append(states[best])
        i = best
    return out, out_states


def _changes_per_action(task) -> int | None:
    """The most atoms one action of ``task`` can change (its effect literals, conditional ones included), or
    ``None`` where an effect quantifies over objects (``forall``), which bounds nothing."""
    most = 0
    for schema in task.actions:
        if any(group.variables for group in schema.effects):
            return None
        most = max(most, sum(len(group.adds) + len(group.deletes) for group in schema.effects))
    return most


def _one_action_may_reach_later(changed: list[frozenset], i: int, reach: int) -> bool:
    """Whether some state after the next on the plan differs from the ``i``-th in at most ``reach`` atoms
    (``changed[j]``: the atoms step ``j`` changed). Where none does, no action applicable in the ``i``-th state
    leads to one of them, and the shortcut pass need not generate its successors (at 20x spanner 0.1-0.2 s
    a state, most of the pass's time). The difference is kept as the plan goes, in the atoms each step
    changed, so a step costs those, not the state's size."""
    differ: set = set(changed[i])
    for j in range(i + 1, len(changed)):
        differ.symmetric_difference_update(changed[j])
        if len(differ) <= reach:
            return True
    return False
