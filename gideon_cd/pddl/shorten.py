"""Shorten a valid plan by leaving out actions it does not need (greedy action elimination).

A step-by-step planner commits to actions before it knows the rest of the plan, so
its plans carry detours: a block put on the table and picked up again, a truck
sent somewhere and back. :func:`shorten_plan` tries each action in turn: it leaves
it out, replays the rest from the state before it, skipping every later action
that no longer applies, and keeps the shorter plan when the goal still holds at
its end (Nakhost and Müller's *action elimination*, 2010). The result is a
subsequence of the plan, executable step by step and reaching the goal, so
it keeps every guarantee the plan had; it is never longer, and the same plan
always gives the same result. It is not optimal: a detour whose actions each
serve a later one stays.
"""

from __future__ import annotations

from collections.abc import Sequence

from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.simulator import Simulator, State


def shorten_plan(
    sim: Simulator, actions: Sequence[GroundAction], initial_state: State | None = None
) -> list[GroundAction]:
    """``actions`` without the actions the goal does not need, or as given if it is not a valid plan.

    Greedy action elimination from the first action on; ``initial_state`` defaults to the
    problem's. Costs at most one replay of the rest of the plan per action kept or left out, less
    where leaving one out only delays the plan's path.
    """
    return [actions[i] for i in kept_steps(sim, actions, initial_state)]


def kept_steps(sim: Simulator, actions: Sequence[GroundAction], initial_state: State | None = None) -> list[int]:
    """The positions in ``actions`` (0-based, in order) of the actions :func:`shorten_plan` keeps."""
    start = sim.initial_state if initial_state is None else initial_state
    kept = list(range(len(actions)))
    states = _trajectory(sim, start, actions)  # states[i]: the state before the i-th kept action
    if states is None or not sim.goal_reached(states[-1]):
        return kept
    i = 0
    while i < len(kept):
        rest = _replay_skipping(sim, actions, states, kept, i)
        if rest is not None:
            kept[i:] = rest[0]
            states[i + 1 :] = rest[1]
        else:
            i += 1
    return kept


def _trajectory(sim: Simulator, state: State, plan: Sequence[GroundAction]) -> list[State] | None:
    """Every state along ``plan`` from ``state`` (its length plus one), or ``None`` where a step does not apply."""
    states = [state]
    for action in plan:
        if not sim.is_applicable(state, action):
            return None
        state = sim.apply(state, action, check=False)
        states.append(state)
    return states


def _replay_skipping(
    sim: Simulator, actions: Sequence[GroundAction], states: list[State], kept: list[int], left_out: int
) -> tuple[list[int], list[State]] | None:
    """The kept actions after ``kept[left_out]`` from the state before it, without those that no longer apply,
    with the state after each one kept, if the goal holds at its end; else ``None``.

    Once the replay is back on the plan's own path (the state after an action is the one the plan had
    there), the rest is the plan's own and reaches the goal: it is taken as it is, not replayed.
    """
    state = states[left_out]
    rest: list[int] = []
    after: list[State] = []
    for j in range(left_out + 1, len(kept)):
        action = actions[kept[j]]
        if sim.is_applicable(state, action):
            state = sim.apply(state, action, check=False)
            rest.append(kept[j])
            after.append(state)
            if state == states[j + 1]:
                return rest + kept[j + 1 :], after + states[j + 2 :]
    return (rest, after) if sim.goal_reached(state) else None
