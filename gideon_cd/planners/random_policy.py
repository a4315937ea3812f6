"""``random``: the no-model baseline: a uniformly random choice among the actions the state constraint allows.

It walks like state mode without a model: at each state it takes one of the
applicable actions at random, skipping those that lead back to a state already
on its path unless nothing else is left (the constraint's loop avoidance), and
stops at the goal, at a dead end, or after ``max_steps``. What a model adds over
this row is what it learned; a domain where this row scores close to the model
tests nothing. It never backtracks, so it is a policy, not a complete planner.
The walk of a problem is seeded by the problem's own text, so a rerun draws the
same plan. Its plan is shortened as ``plan()`` shortens a model's
(:func:`gideon_cd.pddl.shorten.shorten_plan`; ``shorten=False``: as walked), and its
stats' ``written`` is the length walked.

``random-helpful`` is the same walk under state mode's helpful-action pruning: where one
of FF's helpful actions (:func:`gideon_cd.planners.helpful.helpful_set`) is allowed, it takes one
of those at random (:func:`gideon_cd.planners.helpful.allowed_actions`, the state constraint's own
rule). Against it the model row shows what the model adds beyond the pruning.
"""

from __future__ import annotations

import hashlib
import random
import time

from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.shorten import shorten_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import Task
from gideon_cd.planners.base import PlanFailure, Planner
from gideon_cd.planners.helpful import allowed_actions, helpful_set

DEFAULT_MAX_STEPS = 200


class RandomPolicy(Planner):
    """Uniform random applicable actions with loop avoidance; ``seed`` mixes into each problem's own seed.

    ``helpful``: prune each choice to the helpful actions (:func:`gideon_cd.planners.helpful.helpful_set`)
    where one of them is new, as state mode prunes a model of a format with a helpful line (every such
    format prunes to the same set).
    """

    name = "random"
    helpful: bool = False  # whether FF's helpful actions prune the choice

    def __init__(
        self, max_steps: int = DEFAULT_MAX_STEPS, seed: int = 0, helpful: bool | None = None, shorten: bool = True
    ) -> None:
        self.max_steps = max_steps
        self.seed = seed
        self.helpful = type(self).helpful if helpful is None else helpful
        self.shorten = shorten

    def _plan(self, task: Task, time_limit: float, memory_limit_mb: int, stats: dict) -> list[GroundAction]:
        deadline = time.perf_counter() + time_limit
        digest = hashlib.sha256(f"{self.seed}\n{task.domain_text}\n{task.problem_text}".encode()).digest()
        rng = random.Random(digest)
        sim = Simulator(task)
        state = sim.initial_state
        visits = {state: 1}
        plan: list[GroundAction] = []
        while not sim.goal_reached(state):
            if len(plan) >= self.max_steps:
                raise PlanFailure("step-limit", f"goal not reached in {self.max_steps} random steps")
            if time.perf_counter() > deadline:
                raise PlanFailure("timeout", f"goal not reached within {time_limit:g} s")
            successors = dict(sim.successors(state))
            if not successors:
                raise PlanFailure("dead-end", f"no applicable action after {len(plan)} steps")
            line = helpful_set(sim, state) if self.helpful else ()
            allowed = allowed_actions(successors, visits, preferred=line)
            action = allowed[rng.randrange(len(allowed))]
            state = successors[action]
            visits[state] = visits.get(state, 0) + 1
            plan.append(action)
        stats["steps"] = stats["written"] = len(plan)
        return shorten_plan(sim, plan) if self.shorten else plan


class RandomHelpfulPolicy(RandomPolicy):
    """The random walk pruned to the helpful actions wherever one is allowed, as state mode prunes the bundled
    (``ranked-best``) model, or any model whose prompt has a helpful line."""

    name = "random-helpful"
    helpful = True
