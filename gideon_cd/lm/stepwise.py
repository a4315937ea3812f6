"""Plans from ``step``-format models: one generation per action, each prompted with the state it starts from."""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import replace

from gideon_cd.decoding.modes import Mode
from gideon_cd.errors import WorkStopped
from gideon_cd.lm.context import PlanContext
from gideon_cd.lm.fallback import Pace, Progress, falls_back, walk_time_limit
from gideon_cd.lm.generation import GenerationRun
from gideon_cd.lm.prompts import LINE_FORMATS, build_prompt, helpful_set
from gideon_cd.lm.results import PlannedStep, PlanResult, Status, last_result
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.validate import ValidationReport, replay


class StepwiseRun:
    """A plan from a ``step``-format model: one generation per action, each prompted with the current state.

    The simulator computes each new state and it becomes the next prompt; in state mode
    every earlier state of the plan is passed to the constraint, so loop avoidance spans
    the whole plan. The plan ends when the goal holds (checked before each call, so the
    model is never asked past it), at a dead end, at ``max_steps``, at its time limit (where a fallback
    search may follow, its share of it: :func:`gideon_cd.lm.fallback.walk_time_limit`; and there once its
    h_FF stops improving or its pace cannot reach the goal in its time: :class:`gideon_cd.lm.fallback.Progress`),
    or (free and grammar modes) at the first line that is not an applicable action, which makes it ``invalid``.
    """

    def __init__(self, context: PlanContext):
        self.context, self.sim, self.options, self.mode = context, context.sim, context.options, context.mode
        self.initial = self.sim.initial_state if context.state is None else context.state
        self.state, self.visited = self.initial, [self.initial]  # every state of the plan so far, repeats too
        self.actions: list[GroundAction] = []
        self.times: list[float] = []
        self.texts: list[str] = []
        self.tokens = 0
        self.ended: Status | None = None  # the status a generation ended the plan with, if any
        self.over = False
        watched = falls_back(self.options, self.mode) and context.loaded.prompt_format in LINE_FORMATS
        # a walk a search may follow hands over once it stalls, or detours past its domain's factor
        self.progress = Progress(context.detour_factor) if watched else None

    def run(self) -> Iterator[PlannedStep | PlanResult]:
        """Plan alone: one ``generate`` call per action."""
        while (step := self.next_step()) is not None:
            planned = self.take(last_result(step.run()))
            if planned is not None:
                yield planned
        yield self.result()

    def next_step(self) -> GenerationRun | None:
        """The generation of the next action, from the current state; ``None`` once the plan is over.

        :mod:`gideon_cd.lm.batch` runs the steps of many plans together; whoever runs the
        step hands its result to :meth:`take`.
        """
        opts = self.options
        at_goal = opts.stop_at_goal and self.sim.goal_reached(self.state)
        if self.over or at_goal:
            self.over = True
            return None
        limit = walk_time_limit(opts, self.mode)  # all of the time limit, or the walk's share where a search follows
        elapsed = time.monotonic() - self.context.start
        remaining = None if limit is None else limit - elapsed
        whole = None if opts.time_limit is None else opts.time_limit - elapsed
        pace = None if remaining is None else self._pace(remaining, whole)
        on_pace = self.progress is not None and pace is not None and self.progress.on_pace(pace)
        if len(self.actions) >= opts.max_steps and not on_pace:  # a walk a search follows, on pace, goes on
            self.over = True
            return None
        past_share = remaining is not None and remaining <= 0
        if past_share and not on_pace:
            self.ended, self.over = Status.TIMEOUT, True
            return None
        if past_share:
            remaining = whole  # a walk on pace to end within the whole limit goes on past its share
        ctx = self.context
        fmt = ctx.loaded.prompt_format
        try:  # the prompt's helpful line and the pruning ground and evaluate the task, under the plan's budget
            if self.progress is not None and self.progress.stalled(self.sim, self.state, pace):
                self.ended, self.over = Status.STALLED, True
                return None
            prompt = build_prompt(ctx.sim.task, fmt, self.state, self.sim, constant_facts=ctx.constant_facts)
            pruned = self.mode == Mode.STATE and ctx.prune_line
            preferred = helpful_set(self.sim, fmt, self.state) if pruned else None
        except WorkStopped as exc:  # out of time or cancelled while building the prompt: the plan ends so
            self.ended, self.over = Status(exc.status), True
            return None
        step = replace(
            ctx, state=self.state, options=replace(opts, max_steps=1, time_limit=remaining), start=time.monotonic()
        )
        return GenerationRun(step, prompt, tuple(self.visited[:-1]), preferred)  # the states before this one

    def _pace(self, remaining: float, whole: float | None) -> Pace | None:
        """The walk's steps after its first and the seconds they took (the first also reads, grounds and names the
        task: at 5x spanner its 2 s made 100 steps of 20 ms look like 200 s); ``None`` before the second."""
        if len(self.times) < 2:
            return None
        return Pace(len(self.times) - 1, self.times[-1] - self.times[0], remaining, whole, self.options.time_limit)

    def take(self, result: PlanResult) -> PlannedStep | None:
        """Add the action one step's generation gave (its :class:`PlannedStep`), or end the plan (``None``)."""
        self.tokens += result.tokens_generated
        self.texts.append(result.text)
        if not result.actions:  # EOS at once: fine at the goal, else a dead end (or garbage text)
            self.ended = None if self.sim.goal_reached(self.state) else _without_action(result.status)
            self.over = True
            return None
        self.actions.append(result.actions[0])
        if result.report.failure is not None:  # free or grammar mode wrote an inapplicable action
            self.ended, self.over = Status.INVALID, True  # the action stays in the plan: the report says where it fails
            return None
        self.state = result.report.final_state  # the generation's replay already applied the action
        self.visited.append(self.state)
        self.times.append(time.monotonic() - self.context.start)
        if result.status in (Status.CANCELLED, Status.TIMEOUT):
            self.ended, self.over = result.status, True
        return PlannedStep(len(self.actions) - 1, self.actions[-1], self.times[-1])

    def result(self) -> PlanResult:
        """The plan so far, replayed from its initial state."""
        report = replay(self.sim, self.actions, self.initial)
        return PlanResult(
            actions=list(self.actions),
            status=self._status(report, self.ended),
            report=report,
            tokens_generated=self.tokens,
            time_to_first_action_s=self.times[0] if self.times else None,
            total_time_s=time.monotonic() - self.context.start,
            action_times_s=list(self.times),
            mode=self.mode,
            text="".join(self.texts),
            from_state="problem" if self.context.state is None else "given",
        )

    def _status(self, report: ValidationReport, ended: Status | None) -> Status:
        if report.valid:
            return Status.SOLVED
        if ended is not None:
            return ended
        return Status.STEP_LIMIT if self.mode == Mode.STATE else Status.INVALID


def _without_action(status: Status) -> Status:
    """How a plan ends when a generation gave no action short of the goal: its own stop, else invalid text."""
    return status if status in (Status.CANCELLED, Status.TIMEOUT, Status.DEAD_END) else Status.INVALID
