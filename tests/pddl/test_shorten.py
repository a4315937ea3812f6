"""Shortened plans: valid, never longer, the same as a naive replay of the same rewrites gives."""

from __future__ import annotations

import dataclasses
import random

from hypothesis import given, settings
from hypothesis import strategies as st

from gideon_cd.pddl.logic import And, Atom, GroundAction
from gideon_cd.pddl.plan_text import read_plan
from gideon_cd.pddl.shorten import shorten_plan, shortened_steps, shortened_to_the_end
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import Task, load_task
from gideon_cd.pddl.validate import replay
from gideon_cd.resources import domain_path

DOMAINS = ("blocksworld", "gripper", "logistics", "ferry", "miconic", "joint_bar")


def example(domain: str) -> tuple[Task, list[GroundAction]]:
    problem = sorted(domain_path(domain).parent.glob("examples/*.pddl"))[0]
    plan = read_plan(problem.with_suffix(".plan")).actions
    return load_task(domain_path(domain), problem), plan


def naive_shorten(sim: Simulator, plan: list[GroundAction]) -> list[GroundAction]:
    """The same two rewrites without kept states or successors: every try replays the plan from the start."""
    plan = list(plan)
    while True:
        length = len(plan)
        plan = naive_shortcut(sim, naive_eliminate(sim, plan))
        if len(plan) == length:
            return plan


def naive_eliminate(sim: Simulator, plan: list[GroundAction]) -> list[GroundAction]:
    i = 0
    while i < len(plan):
        state = path(sim, plan[:i])[-1]
        rest = []
        for action in plan[i + 1 :]:
            if sim.is_applicable(state, action):
                state = sim.apply(state, action)
                rest.append(action)
        if sim.goal_reached(state):
            plan[i:] = rest
        else:
            i += 1
    return plan


def naive_shortcut(sim: Simulator, plan: list[GroundAction]) -> list[GroundAction]:
    states, out, i = path(sim, plan), [], 0
    while i < len(plan):
        farthest = max(j for j, s in enumerate(states) if s == states[i])
        if farthest > i:
            i = farthest
            continue
        best, step = i + 1, plan[i]
        for action in sim.applicable(states[i]):
            after = sim.apply(states[i], action)
            later = max((j for j, s in enumerate(states) if s == after), default=-1)
            if later > best:
                best, step = later, action
        out.append(step)
        i = best
    return out


def path(sim: Simulator, plan: list[GroundAction]) -> list:
    states = [sim.initial_state]
    for action in plan:
        states.append(sim.apply(states[-1], action))
    return states


def test_a_detour_is_left_out_and_a_needed_plan_kept():
    task, plan = example("blocksworld")
    sim = Simulator(task)
    assert shorten_plan(sim, plan) == plan  # the example's plan needs all its actions
    state = sim.initial_state
    pick = next(a for a in sim.applicable(state) if a.name == "pick-up" or a.name == "unstack")
    held = sim.apply(state, pick)
    back = next(a for a in sim.applicable(held) if sim.apply(held, a) == state)
    detour = [pick, back, *plan]
    assert replay(sim, detour).valid
    assert shorten_plan(sim, detour) == plan


def test_an_invalid_plan_is_handed_back_as_it_is():
    task, plan = example("gripper")
    sim = Simulator(task)
    assert shorten_plan(sim, plan[:-1]) == plan[:-1]  # the goal does not hold at its end
    assert shorten_plan(sim, plan[1:]) == plan[1:]  # its first step does not apply


def random_walk_to_its_end(domain: str, seed: int, steps: int, goals: int) -> tuple[Simulator, list[GroundAction]]:
    """A random walk of ``steps`` from the example's initial state (no loop avoidance: full of detours), and the
    simulator of the task whose goal is ``goals`` of the fluent facts where the walk ends."""
    task, _ = example(domain)
    sim, rng = Simulator(task), random.Random(seed)
    state, walk = sim.initial_state, []
    for _ in range(steps):
        action = rng.choice(sim.applicable(state))
        state = sim.apply(state, action)
        walk.append(action)
    changed = sorted(state - sim.initial_state) or sorted(state)
    goal = And(tuple(Atom(a[0], tuple(a[1:])) for a in rng.sample(changed, min(goals, len(changed)))))
    return Simulator(dataclasses.replace(task, goal=goal)), walk


@settings(max_examples=40, deadline=None)
@given(domain=st.sampled_from(DOMAINS), seed=st.integers(0, 10**6), steps=st.integers(1, 60), goals=st.integers(1, 6))
def test_a_random_walk_to_a_goal_of_its_last_state_shortens_as_the_naive_rewrites_do(domain, seed, steps, goals):
    """Walks without loop avoidance are full of detours; the goal is some of the fluent facts where the walk ends."""
    sim, walk = random_walk_to_its_end(domain, seed, steps, goals)
    assert replay(sim, walk).valid
    short = shorten_plan(sim, walk)
    assert replay(sim, short).valid and len(short) <= len(walk)
    assert short == naive_shorten(sim, walk)
    steps = shortened_steps(sim, walk)
    assert [a for a, _ in steps] == short
    assert [i for _, i in steps] == sorted({i for _, i in steps}) and all(0 <= i < len(walk) for _, i in steps)


@settings(max_examples=40, deadline=None)
@given(domain=st.sampled_from(DOMAINS), seed=st.integers(0, 10**6), steps=st.integers(2, 60), cut=st.floats(0, 1))
def test_a_plan_whose_end_is_already_shortened_shortens_as_if_none_of_it_were(domain, seed, steps, cut):
    """``settled``: a walk's prefix, then its rest shortened from the state the prefix reaches (as the default
    plan's search steps are before they stream): the same result as shortening all of it, told nothing."""
    sim, walk = random_walk_to_its_end(domain, seed, steps, goals=3)
    prefix = walk[: int(cut * steps)]
    plan = prefix + shorten_plan(sim, walk[len(prefix) :], replay(sim, prefix).final_state)
    told = shortened_steps(sim, plan, settled=len(prefix))
    assert told == shortened_steps(sim, plan)
    assert shortened_steps(sim, plan[len(prefix) :], replay(sim, prefix).final_state, settled=0) == [
        (a, i) for i, a in enumerate(plan[len(prefix) :])
    ]  # all of it settled: nothing tried, nothing changed


def test_one_sail_replaces_a_stop_where_nothing_is_done():
    """Ferry: sailing to a port and on with nothing done there becomes one sail (a shortcut); action
    elimination alone cannot find it, as leaving either sail out strands the other."""
    task, plan = example("ferry")
    sim = Simulator(task)
    sail = next(i for i, a in enumerate(plan) if a.name == "sail")
    origin, there = plan[sail].args
    via = next(o for o in sorted(task.objects) if o.startswith("l") and o not in (origin, there))
    detour = [*plan[:sail], GroundAction("sail", (origin, via)), GroundAction("sail", (via, there)), *plan[sail + 1 :]]
    assert replay(sim, detour).valid
    assert shorten_plan(sim, detour) == shorten_plan(sim, plan) == plan
    assert shortened_steps(sim, detour)[sail] == (plan[sail], sail + 1)  # it stands for the second written sail


def test_a_stop_midway_keeps_a_valid_plan_and_the_replays_look_at_the_budget():
    """A budget stopped before shortening gives the plan back as it is; one stopped midway (its stop event set
    by the shortening's own steps) gives a valid plan, no longer than the one it was given."""
    import threading

    from gideon_cd.pddl.budget import Budget

    task, _ = example("ferry")
    sim, rng = Simulator(task), random.Random(7)
    state, walk = sim.initial_state, []
    for _ in range(300):
        action = rng.choice(sim.applicable(state))
        state = sim.apply(state, action)
        walk.append(action)
    sim = Simulator(dataclasses.replace(task, goal=And(tuple(Atom(a[0], tuple(a[1:])) for a in sorted(state)[:3]))))
    stop = threading.Event()
    sim.budget = Budget(None, stop, None)
    stop.set()
    assert shorten_plan(sim, walk) == walk
    stop.clear()
    applied = []
    apply = sim.apply

    def counting(state, action, **kwargs):
        applied.append(action)
        if len(applied) == len(walk) + 100:  # past the first replay of the whole walk
            stop.set()
        return apply(state, action, **kwargs)

    sim.apply = counting
    short = shorten_plan(sim, walk)
    assert replay(Simulator(sim.task), short).valid and len(short) <= len(walk)


def test_shortening_stops_while_one_more_replay_of_the_plan_still_fits_before_the_deadline():
    """The check of the result after shortening is a replay: shortening gives the plan back once less time is left
    than its first replay took, so the answer is not late. Each step here takes 1 ms, so the replay takes 0.3 s at
    least, and a deadline 0.55 s off leaves less than that after it."""
    import time

    from gideon_cd.pddl.budget import Budget

    sim, walk = random_walk_to_its_end("ferry", 7, 300, 3)
    steps, to_the_end = shortened_to_the_end(sim, walk)
    assert len(steps) < len(walk) and to_the_end  # with time enough it shortens, to a round that leaves nothing out
    apply = sim.apply

    def slow(state, action, **kwargs):
        time.sleep(0.001)
        return apply(state, action, **kwargs)

    sim.apply = slow
    deadline = time.monotonic() + 0.55
    sim.budget = Budget(deadline=deadline)
    assert shortened_to_the_end(sim, walk) == ([(a, i) for i, a in enumerate(walk)], False)  # stopped, not done
    assert time.monotonic() < deadline  # back before the deadline, not at it


@settings(max_examples=30, deadline=None)
@given(domain=st.sampled_from(DOMAINS[:-1]), seed=st.integers(0, 10**6), steps=st.integers(2, 40))
def test_replaying_by_the_atoms_that_differ_gives_the_full_replays_steps_and_states(domain, seed, steps):
    """Every action left out in turn: the replay that follows only where its state differs from the plan's gives
    the plain replay's steps and states (joint-bar, left out, has conditional effects: it replays whole)."""
    from gideon_cd.pddl.budget import Budget
    from gideon_cd.pddl.shorten import (
        _changed_atoms,
        _Clock,
        _replay_skipping,
        _replay_skipping_by_difference,
        _StepEffects,
    )

    sim, walk = random_walk_to_its_end(domain, seed, steps, goals=3)
    states = path(sim, walk)
    plan = [(action, i) for i, action in enumerate(walk)]
    effects, clock = _StepEffects.of(sim), _Clock(Budget(), 0.0)
    assert effects is not None and _StepEffects.of(Simulator(example("joint_bar")[0])) is None
    for left_out in range(len(walk)):
        plain = _replay_skipping(sim, plan, states, left_out, clock)
        assert (
            _replay_skipping_by_difference(sim, effects, plan, states, _changed_atoms(states), left_out, clock) == plain
        )
