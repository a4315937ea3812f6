"""``plan()`` and ``stream_plan()``: a language model writes a plan, one action per line.

A plan is prepared (:func:`prepare_plan`: the task loaded, the model's view of it found, its clock
started), then run: a whole-plan model by one generation (:class:`~gideon_cd.lm.generation.GenerationRun`),
a ``step``-format model by one generation per action (:class:`~gideon_cd.lm.stepwise.StepwiseRun`),
and search mode by a best-first search that scores actions with the model (:mod:`gideon_cd.lm.search`).
In state mode the constraint itself ends the plan at the goal, at a dead end or at the step limit.
Whatever the mode, the result is replayed in the simulator (:func:`gideon_cd.pddl.validate.replay`);
text a model writes can never crash anything, it only makes the result ``invalid``. A state-mode walk
that ends short of the goal hands the time left to the builtin h_FF search (:mod:`gideon_cd.lm.fallback`,
:meth:`PreparedPlan.completed`), unless ``fallback=None``. Many problems at
once, their rows decoded together: :mod:`gideon_cd.lm.batch` (``plan_many``), which runs the same run
objects a row each. The options of a plan are one :class:`~gideon_cd.lm.options.PlanOptions`.
"""

from __future__ import annotations

import functools
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from gideon_cd.decoding.modes import DEFAULT_MODE, Mode, check_mode
from gideon_cd.errors import GideonError, WorkStopped
from gideon_cd.lm.context import PlanContext
from gideon_cd.lm.fallback import hands_over, planned_on
from gideon_cd.lm.generation import GenerationRun, parse_line
from gideon_cd.lm.lite import PromptCache
from gideon_cd.lm.loading import LoadedModel, is_lite, planning_model
from gideon_cd.lm.options import DEFAULT_MAX_NODES, PlanOptions
from gideon_cd.lm.prompts import LINE_FORMATS, STEPWISE_FORMATS, build_prompt
from gideon_cd.lm.recognition import ModelView, model_view
from gideon_cd.lm.results import STATUSES, FoundBy, PlannedStep, PlanResult, Status, last_result
from gideon_cd.lm.stepwise import StepwiseRun
from gideon_cd.pddl.budget import Budget
from gideon_cd.pddl.logic import GroundAtom
from gideon_cd.pddl.plan_text import parse_plan
from gideon_cd.pddl.shorten import shortened_steps
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.state import State, state_from_atoms
from gideon_cd.pddl.task import Task, load_task
from gideon_cd.pddl.validate import replay
from gideon_cd.planners.grounding import check_grounding_size

__all__ = [
    "DEFAULT_MAX_NODES",
    "STATUSES",
    "FoundBy",
    "PlanOptions",
    "PlannedStep",
    "PlanResult",
    "PreparedPlan",
    "Status",
    "parse_line",
    "plan",
    "prepare_plan",
    "prompt_for",
    "stream_plan",
]

prompt_for = build_prompt  # the prompt of a task in a format, from a given state (one definition: prompts.py)


def plan(
    domain: str | Path | Task,
    problem: str | Path | None = None,
    model: Any = None,
    mode: Mode | str = DEFAULT_MODE,
    *,
    options: PlanOptions | None = None,
    initial_state: Iterable[GroundAtom | str] | None = None,
    stop_event: threading.Event | None = None,
    **overrides: Any,
) -> PlanResult:
    """Plan ``problem`` with ``model`` in ``mode``; see :func:`stream_plan` for the arguments.

    Unlike :func:`stream_plan`, ``shorten`` is on by default: the plan comes whole, without the
    actions its goal does not need; and ``restart_search`` is on by default: where the model's walk ended
    at a dead end, the fallback search may start again from the initial state.
    """
    chosen = (options or PlanOptions()).merged(overrides, shorten=True)
    return last_result(
        stream_plan(domain, problem, model, mode, options=chosen, initial_state=initial_state, stop_event=stop_event)
    )


def stream_plan(
    domain: str | Path | Task,
    problem: str | Path | None = None,
    model: Any = None,
    mode: Mode | str = DEFAULT_MODE,
    *,
    options: PlanOptions | None = None,
    initial_state: Iterable[GroundAtom | str] | None = None,
    stop_event: threading.Event | None = None,
    **overrides: Any,
) -> Iterator[PlannedStep | PlanResult]:
    """Yield a :class:`PlannedStep` per generated action, then exactly one :class:`PlanResult`.

    ``domain``/``problem`` are file paths (or a loaded :class:`Task` and ``None``; for PDDL text,
    :func:`gideon_cd.pddl.task.parse_task` gives the Task);
    ``model`` is anything :func:`gideon_cd.lm.loading.load_model` accepts; ``options`` (a
    :class:`~gideon_cd.lm.options.PlanOptions`, default its defaults) are the plan's options, and a keyword
    argument named after one of its fields overrides that field (``plan(d, p, max_steps=20)`` is
    ``plan(d, p, options=PlanOptions(max_steps=20))``); ``stop_event`` cancels the plan; ``initial_state``
    replaces the problem's init (replanning with the same goal; the fluent facts that hold now,
    static ones come from the problem: :func:`gideon_cd.pddl.state.state_from_atoms`); ``temperature`` 0 is greedy;
    ``stop_at_goal`` and ``avoid_loops`` tune the state constraint (see
    :class:`gideon_cd.decoding.state.StateConstraintProcessor`); a domain the model was not
    trained on raises :class:`~gideon_cd.lm.recognition.UnknownDomainError` unless ``any_domain``
    (one it knows under other names is planned in its names and mapped back); other keyword arguments go to
    ``model.generate`` (:attr:`PlanOptions.generate`: ``num_beams``, ``top_p``, ``max_new_tokens``...).
    ``mode="search"`` searches instead of generating (:func:`gideon_cd.lm.search.search_plan`: its steps
    come only once the whole plan is found; ``max_nodes`` bounds the nodes it expands). ``anytime``
    (search mode only, else a GideonError) keeps searching after the first plan for shorter ones until
    ``time_limit``, ``max_nodes``, ``stop_event`` or the end of the search space; still nothing is
    streamed until then, when the best plan's steps come at once, and ``result.search.improvements``
    lists every plan found. ``helpful_pruning`` (state mode, a model whose prompt has a helpful line:
    ``helpful`` and the ``ranked`` formats) lets the model choose only among the state's helpful
    actions (:func:`gideon_cd.lm.prompts.helpful_set`) wherever one of them is allowed, as FF prunes
    its search; the other allowed actions remain where none is (see
    :class:`gideon_cd.decoding.plan_tree.PlanTree`). It applies in the domains where the model's
    recorded pruning check allows it (:func:`gideon_cd.lm.recognition.model_prunes_line`: the
    bundled model's, all but spanner). ``shorten`` leaves out of a solved plan the actions its goal does not
    need (:func:`gideon_cd.pddl.shorten.shorten_plan`): the steps still stream as written, and the result
    holds the shortened plan, with ``shortened_from`` the number written where that is more.
    ``time_limit`` is 60 s by default (:data:`~gideon_cd.lm.options.DEFAULT_TIME_LIMIT`; ``None``: no limit).
    ``fallback`` (state mode; default ``"builtin"``, ``None``: off): a walk that ends short of the goal
    (step limit, dead end, 25 steps without a better h_FF, or half the time limit spent) hands the time left
    to the builtin h_FF search
    from the state it reached, whose steps stream after the model's (:mod:`gideon_cd.lm.fallback`);
    ``result.found_by`` says which part found the plan. ``restart_search`` (off by default here, on in
    :func:`plan`): where the walk's last state is a dead end, the search starts again from the initial
    state, so the steps streamed are then not a prefix of the result.
    """
    mode = check_mode(mode)
    chosen = (options or PlanOptions()).merged(overrides, shorten=False)
    chosen.check(mode)
    loaded = planning_model(model, mode, chosen)  # a folder or None: the lite runtime where it gives the same plan
    prepared = prepare_plan(domain, problem, loaded, mode, chosen, initial_state, stop_event)
    yield from prepared.in_user_names(prepared.items())


@dataclass(frozen=True)
class PreparedPlan:
    """One problem made ready to plan: its run context on the model's view, and the way back to the user's names.

    :func:`stream_plan` runs it alone; :mod:`gideon_cd.lm.batch` runs many together.
    """

    context: PlanContext
    view: ModelView
    task: Task  # the user's task
    user_state: State | None  # the user's initial state, in the user's names
    stopped: Status | None = None  # timeout/cancelled while the view was found: the plan ends before its model runs

    @property
    def stepwise(self) -> bool:
        return self.context.loaded.prompt_format in STEPWISE_FORMATS

    def items(self) -> Iterator[PlannedStep | PlanResult]:
        """The plan's steps and result on the model's view, planned alone."""
        ctx = self.context
        if self.stopped is not None:
            return iter([self.stopped_result(self.stopped)])
        if ctx.mode == Mode.SEARCH:
            from gideon_cd.lm.search import search_plan

            return search_plan(ctx)
        if self.stepwise:
            return StepwiseRun(ctx).run()
        return self.whole_plan_run().run()

    def stopped_result(self, status: Status) -> PlanResult:
        """The empty plan of a request stopped (``status``: timeout or cancelled) before its model ran."""
        ctx = self.context
        report = replay(ctx.sim, [], ctx.state)
        return PlanResult(
            actions=[],
            status=Status.SOLVED if report.valid else status,
            report=report,
            tokens_generated=0,
            time_to_first_action_s=None,
            total_time_s=time.monotonic() - ctx.start,
            mode=ctx.mode,
            from_state="problem" if ctx.state is None else "given",
        )

    def whole_plan_run(self) -> GenerationRun:
        """The one generation of a whole-plan (not stepwise) model."""
        ctx = self.context
        prompt = build_prompt(ctx.sim.task, ctx.loaded.prompt_format, ctx.state, constant_facts=ctx.constant_facts)
        return GenerationRun(ctx, prompt)

    def to_user(self, item: PlannedStep | PlanResult) -> PlannedStep | PlanResult:
        """A step or result made on the model's view as the caller gets it: in the user's action and object
        names, and a solved result shortened where the options ask (:meth:`shortened`).

        A result's report replays the mapped plan on the user's own task, so what is
        reported valid is valid for the files the user gave.
        """
        view = self.view
        if isinstance(item, PlannedStep):
            return item if view.renaming is None else replace(item, action=view.action_to_user(item.action))
        # shortened on the model's view, whose simulator keeps the successors its decoding expanded on the way
        item = self.shortened(item)
        if view.renaming is not None:
            actions = [view.action_to_user(a) for a in item.actions]
            report = replay(self.user_sim, actions, self.user_state)
            item = replace(item, actions=actions, report=report, text=self._text_to_user(item.text))
        return item

    @functools.cached_property
    def user_sim(self) -> Simulator:
        """The simulator of the user's task: the model's own where the model plans it under its names."""
        sim = self.context.sim
        return sim if self.view.renaming is None else Simulator(self.task, budget=sim.budget)

    def shortened(self, result: PlanResult) -> PlanResult:
        """``result`` (on the model's view) without the actions its goal does not need, if the options ask for that
        and it is solved; its time includes the shortening."""
        if not (self.context.options.shorten and result.solved):
            return result
        sim, state = self.context.sim, self.context.state
        start = time.monotonic()
        settled = len(result.actions) - result.settled_steps if result.settled_steps else None
        steps = shortened_steps(sim, result.actions, state, settled=settled)
        if len(steps) == len(result.actions):
            return result
        actions = [action for action, _ in steps]
        timed = len(result.action_times_s) == len(result.actions)
        times = [result.action_times_s[i] for _, i in steps] if timed else []
        report = replay(sim, actions, state)
        elapsed = result.total_time_s + time.monotonic() - start
        return replace(
            result,
            actions=actions,
            report=report,
            total_time_s=elapsed,
            action_times_s=times,
            shortened_from=len(result.actions),
            settled_steps=0,  # they counted the written plan's last actions, which this plan need not end in
        )

    def _text_to_user(self, text: str) -> str:
        """The model's text with every line that is an action in the user's names (other lines as written),
        so that a reader of ``PlanResult.text`` (the benchmark's strict parse) sees the plan it was given."""
        lines = []
        for line in text.split("\n"):
            try:
                parsed = parse_plan(line + "\n").actions if line.strip() else []
            except GideonError:
                parsed = []
            lines.append(str(self.view.action_to_user(parsed[0])) if len(parsed) == 1 else line)
        return "\n".join(lines)

    def in_user_names(self, items: Iterator[PlannedStep | PlanResult]) -> Iterator[PlannedStep | PlanResult]:
        """``items`` (made on the model's view) as the caller gets them: steps by :meth:`to_user`, the result by
        :meth:`completed`."""
        for item in items:
            if isinstance(item, PlannedStep):
                yield self.to_user(item)
            else:
                yield from self.completed(item)

    def completed(self, result: PlanResult) -> Iterator[PlannedStep | PlanResult]:
        """The plan's last items from its result on the model's view, in the user's names (:meth:`to_user`, which
        also shortens): where the walk ended short of the goal with time left, the fallback search's steps and
        the plan it completes (:func:`gideon_cd.lm.fallback.planned_on`); else the result itself. Either way a
        solved result says which part found it (``found_by``).

        The search runs on the model's view too: its simulator has the grounding and the successors the walk's
        prompts built (at 10x logistics the grounding alone took 10 s), and the view is the user's task renamed.
        """
        if result.solved:
            yield self.to_user(replace(result, found_by=FoundBy.MODEL))
            return
        ctx = self.context
        if not hands_over(ctx, result):
            yield self.to_user(result)
            return
        initial = ctx.sim.initial_state if ctx.state is None else ctx.state
        restart = bool(ctx.options.restart_search)
        for item in planned_on(ctx.sim, result, initial, ctx.start, restart=restart):
            yield self.to_user(item)


def prepare_plan(
    domain: str | Path | Task,
    problem: str | Path | None,
    loaded: LoadedModel,
    mode: Mode,
    options: PlanOptions,
    initial_state: Iterable[GroundAtom | str] | None = None,
    stop_event: threading.Event | None = None,
) -> PreparedPlan:
    """Load the task, find the model's view of it and the state to start from; the plan's clock starts here,
    before the files are read.

    ``options`` are taken as they are (:meth:`PlanOptions.merged` gives a call's), ``mode`` checked
    (:func:`~gideon_cd.decoding.modes.check_mode`).
    """
    if options.max_steps < 0:
        raise GideonError(f"max_steps must be >= 0, got {options.max_steps}")
    start = time.monotonic()  # reading the files is on the clock too (at 20x miconic, 4.5 s of it)
    task = domain if isinstance(domain, Task) else load_task(domain, problem)
    if loaded.prompt_format in LINE_FORMATS:  # its prompts ground the task: one too large is refused before the rest
        check_grounding_size(Simulator(task, budget=Budget(max_grounding=options.max_grounding)))
    budget = Budget.starting(start, options.time_limit, stop_event, options.max_grounding)
    stopped = None
    try:  # naming a large problem's objects takes seconds: under the plan's budget
        view = model_view(task, loaded, any_domain=options.any_domain, budget=budget)
    except WorkStopped as exc:  # the plan ends at once (items()); batched rows end on the budget spent
        view, stopped = ModelView(task), Status(exc.status)
    user_state = None if initial_state is None else state_from_atoms(task, initial_state, where="initial_state")
    state = None if user_state is None else view.state_to_model(user_state)
    prune = options.helpful_pruning and view.prune_line
    # the plan's own task starts where the plan does: a task of many fluent atoms is grounded from its initial
    # state (grounds_from_init), and a given state may hold facts that the problem's init never leads to
    planned = view.task if state is None else replace(view.task, init=frozenset(state))
    sim = Simulator(planned, budget=budget)  # grounding, h_FF and shortening for this plan honour its budget
    context = PlanContext(
        loaded=loaded,
        sim=sim,
        state=state,
        mode=mode,
        options=options,
        stop_event=stop_event,
        start=start,
        constant_facts=view.constant_facts,
        prune_line=prune,
        detour_factor=view.detour_factor,
        prompt_cache=PromptCache() if is_lite(loaded) else None,  # a stepwise plan's steps re-read only what changed
    )
    return PreparedPlan(context, view, task, user_state, stopped)
