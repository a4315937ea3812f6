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
    start = sim.initial_state if initial_state is None else initial_state
    plan = list(actions)
    states = _trajectory(sim, start, plan)  # states[i]: the state before plan[i]
    if states is None or not sim.goal_reached(states[-1]):
        return plan
    i = 0
    while i < len(plan):
        rest = _replay_skipping(sim, states, plan, i)
        if rest is not None:
            plan[i:] = rest[0]
            states[i + 1 :] = rest[1]
        else:
            i += 1
    return plan


def _trajectory(sim: Simulator, state: State, plan: list[GroundAction]) -> list[State] | None:
    """Every state along ``plan`` from ``state`` (its length plus one), or ``None`` where a step does not apply."""
    states = [state]
    for action in plan:
        if not sim.is_applicable(state, action):
            return None
        state = sim.apply(state, action, check=False)
        states.append(state)
    return states


def _replay_skipping(
    sim: Simulator, states: list[State], plan: list[GroundAction], left_out: int
) -> tuple[list[GroundAction], list[State]] | None:
    """The plan after ``plan[left_out]`` from the state before it, without the actions that no longer apply,
    with the state after each one kept, if the goal holds at its end; else ``None``.

    Once the replay is back on the plan's own path (the state after an action is the one the plan had
    there), the rest is the plan's own and reaches the goal: it is taken as it is, not replayed.
    """
    state = states[left_out]
    kept: list[GroundAction] = []
    after: list[State] = []
    for j in range(left_out + 1, len(plan)):
        action = plan[j]
        if sim.is_applicable(state, action):
            state = sim.apply(state, action, check=False)
            kept.append(action)
            after.append(state)
            if state == states[j + 1]:
                return kept + plan[j + 1 :], after + states[j + 2 :]
    return (kept, after) if sim.goal_reached(state) else None
