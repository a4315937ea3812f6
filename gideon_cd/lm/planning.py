"""``plan()`` and ``stream_plan()``: a language model writes a plan, one action per line.

Generation runs ``model.generate`` (so every search strategy and generation
option of ``transformers`` works) in a worker thread; a streamer hands each new
token back, and an action is yielded the moment its line's newline is
generated. A stopping criterion ends generation on ``stop_event``, on
``time_limit``, when the consumer closes the stream, and (free and grammar
modes) after ``max_steps`` lines; in state mode the constraint itself ends the
plan at the goal, at a dead end or at the step limit. Whatever the mode, the
result is replayed in the simulator (:func:`gideon_cd.pddl.validate.replay`); text a
model writes can never crash anything, it only makes the result ``invalid``.
Search mode generates nothing: :mod:`gideon_cd.lm.search` scores actions with the model.
Many problems at once, their rows decoded together: :mod:`gideon_cd.lm.batch` (``plan_many``),
which runs the same :class:`_Run` and :class:`_StepwiseRun` objects a row each.
"""

from __future__ import annotations

import functools
import queue
import re
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gideon_cd.decoding.modes import DEFAULT_MODE, Mode, check_mode, make_processors
from gideon_cd.errors import GideonError, InternalError, PlanSyntaxError
from gideon_cd.lm.loading import LoadedModel, is_lite, load_model, pad_token_id
from gideon_cd.lm.options import DEFAULT_MAX_NODES
from gideon_cd.lm.prompts import STEPWISE_FORMATS, build_prompt, helpful_set, prompt_ids
from gideon_cd.lm.recognition import ModelView, model_view
from gideon_cd.pddl.logic import GroundAction, GroundAtom
from gideon_cd.pddl.plan_text import format_plan, parse_plan
from gideon_cd.pddl.shorten import shortened_steps
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.state import State, state_from_atoms
from gideon_cd.pddl.task import Task, load_task
from gideon_cd.pddl.validate import ValidationReport, replay

if TYPE_CHECKING:
    from gideon_cd.lm.search import SearchStats


class Status(StrEnum):
    """Why a plan ended; members are their own names as strings (``Status.SOLVED == "solved"``)."""

    SOLVED = "solved"  # the goal holds after the last action, every action applicable
    DEAD_END = "dead-end"  # state mode: no applicable action left (loop avoidance included)
    STEP_LIMIT = "step-limit"  # max_steps actions written without reaching the goal
    INVALID = "invalid"  # free or grammar mode: a line that is not an applicable action, or no goal
    CANCELLED = "cancelled"  # stop_event, or the consumer closed the stream
    TIMEOUT = "timeout"  # time_limit ran out
    UNSOLVABLE = "unsolvable"  # search mode: no plan within max_steps (gideon_cd.lm.search.search_plan)
    NODE_LIMIT = "node-limit"  # search mode: max_nodes nodes expanded without reaching the goal


STATUSES: tuple[Status, ...] = tuple(Status)
_LINE = re.compile(r"\(([^\s()]+)((?: [^\s()]+)*)\)")


@dataclass(frozen=True)
class PlannedStep:
    """One action as soon as it was generated; ``index`` is 0-based, ``elapsed_s`` since the call began."""

    index: int
    action: GroundAction
    elapsed_s: float

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "action": str(self.action), "elapsed_s": round(self.elapsed_s, 6)}


@dataclass(frozen=True)
class PlanResult:
    """The finished plan, why it ended, its validation and its timings."""

    actions: list[GroundAction]
    status: Status
    report: ValidationReport
    tokens_generated: int
    time_to_first_action_s: float | None
    total_time_s: float
    action_times_s: list[float] = field(default_factory=list)  # when each was written (shortened: what it stands for)
    mode: Mode = DEFAULT_MODE
    text: str = ""
    from_state: str = "problem"  # "problem": its :init; "given": the caller's initial_state (replanning)
    search: SearchStats | None = None  # search mode: nodes, model calls, time in the model and the simulator
    shortened_from: int | None = None  # the number of actions written, where shortening left some out

    @property
    def solved(self) -> bool:
        return self.status == Status.SOLVED

    @property
    def plan_text(self) -> str:
        return format_plan(self.actions)

    def to_dict(self) -> dict[str, Any]:
        """The one JSON shape of a plan: ``gideon-cd plan --json``, ``POST /v1/plan`` and the library."""
        return {
            "status": str(self.status),
            "mode": str(self.mode),
            "from_state": self.from_state,
            "plan": self.plan_text,
            "actions": [str(a) for a in self.actions],
            "steps": len(self.actions),
            "valid": self.report.valid,
            "report": self.report.to_dict(),
            "tokens_generated": self.tokens_generated,
            "time_to_first_action_s": self.time_to_first_action_s,
            "total_time_s": self.total_time_s,
            "action_times_s": list(self.action_times_s),
            "search": None if self.search is None else self.search.to_dict(),
            "shortened_from": self.shortened_from,
        }


def plan(  # noqa: PLR0913 -- the public API: keyword options, as generate() has
    domain: str | Path | Task,
    problem: str | Path | None = None,
    model: Any = None,
    mode: Mode | str = DEFAULT_MODE,
    *,
    initial_state: Iterable[GroundAtom | str] | None = None,
    max_steps: int = 200,
    temperature: float = 0.0,
    stop_event: threading.Event | None = None,
    time_limit: float | None = None,
    stop_at_goal: bool = True,
    avoid_loops: bool = True,
    any_domain: bool = False,
    max_nodes: int = DEFAULT_MAX_NODES,
    anytime: bool = False,
    helpful_pruning: bool = True,
    shorten: bool = True,
    **generation_kwargs: Any,
) -> PlanResult:
    """Plan ``problem`` with ``model`` in ``mode``; see :func:`stream_plan` for the arguments.

    Unlike :func:`stream_plan`, ``shorten`` is on by default: the plan comes whole, without the
    actions its goal does not need.
    """
    return _last(
        stream_plan(
            domain,
            problem,
            model,
            mode,
            initial_state=initial_state,
            max_steps=max_steps,
            temperature=temperature,
            stop_event=stop_event,
            time_limit=time_limit,
            stop_at_goal=stop_at_goal,
            avoid_loops=avoid_loops,
            any_domain=any_domain,
            max_nodes=max_nodes,
            anytime=anytime,
            helpful_pruning=helpful_pruning,
            shorten=shorten,
            **generation_kwargs,
        )
    )


def stream_plan(  # noqa: PLR0913 -- the public API: keyword options, as generate() has
    domain: str | Path | Task,
    problem: str | Path | None = None,
    model: Any = None,
    mode: Mode | str = DEFAULT_MODE,
    *,
    initial_state: Iterable[GroundAtom | str] | None = None,
    max_steps: int = 200,
    temperature: float = 0.0,
    stop_event: threading.Event | None = None,
    time_limit: float | None = None,
    stop_at_goal: bool = True,
    avoid_loops: bool = True,
    any_domain: bool = False,
    max_nodes: int = DEFAULT_MAX_NODES,
    anytime: bool = False,
    helpful_pruning: bool = True,
    shorten: bool = False,
    **generation_kwargs: Any,
) -> Iterator[PlannedStep | PlanResult]:
    """Yield a :class:`PlannedStep` per generated action, then exactly one :class:`PlanResult`.

    ``domain``/``problem`` are file paths (or a loaded :class:`Task` and ``None``; for PDDL text,
    :func:`gideon_cd.pddl.task.parse_task` gives the Task);
    ``model`` is anything :func:`gideon_cd.lm.loading.load_model` accepts; ``initial_state``
    replaces the problem's init (replanning with the same goal; the fluent facts that hold now,
    static ones come from the problem: :func:`gideon_cd.pddl.state.state_from_atoms`); ``temperature`` 0 is greedy;
    ``stop_at_goal`` and ``avoid_loops`` tune the state constraint (see
    :class:`gideon_cd.decoding.state.StateConstraintProcessor`); a domain the model was not
    trained on raises :class:`~gideon_cd.lm.recognition.UnknownDomainError` unless ``any_domain``
    (one it knows under other names is planned in its names and mapped back); other keyword arguments go to
    ``model.generate`` (``num_beams``, ``top_p``, ``max_new_tokens``, ``repetition_penalty``...).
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
    """
    mode = check_mode(mode)
    options = _Options(
        mode, max_steps, temperature, stop_event, time_limit, stop_at_goal, avoid_loops, generation_kwargs, anytime,
        helpful_pruning, shorten,
    )  # fmt: skip
    prepared = prepare_plan(domain, problem, load_model(model), options, initial_state, any_domain=any_domain)
    yield from prepared.in_user_names(prepared.items(max_nodes))


@dataclass(frozen=True)
class _Context:
    """What every run of one plan shares: the model, the simulator of the model's view of the task, the state
    the plan starts from (``None``: the problem's init), the caller's options, when the plan began (a
    ``time.monotonic()`` value) and the prompts' left-out static facts (``None``: no static line)."""

    loaded: Any
    sim: Simulator
    state: State | None
    options: _Options
    start: float
    constant_facts: frozenset | None = None
    prune_line: bool = False  # helpful_pruning asked for, and the model's domain allows it (model_prunes_line)


@dataclass(frozen=True)
class PreparedPlan:
    """One problem made ready to plan: its run context on the model's view, and the way back to the user's names.

    :func:`stream_plan` runs it alone; :mod:`gideon_cd.lm.batch` runs many together.
    """

    context: _Context
    view: ModelView
    task: Task  # the user's task
    user_state: State | None  # the user's initial state, in the user's names

    @property
    def stepwise(self) -> bool:
        return self.context.loaded.prompt_format in STEPWISE_FORMATS

    def items(self, max_nodes: int = DEFAULT_MAX_NODES) -> Iterator[PlannedStep | PlanResult]:
        """The plan's steps and result on the model's view, planned alone."""
        ctx = self.context
        if ctx.options.mode == Mode.SEARCH:
            from gideon_cd.lm.search import search_plan

            return search_plan(ctx, max_nodes)
        if self.stepwise:
            return _StepwiseRun(ctx).run()
        return self.whole_plan_run().run()

    def whole_plan_run(self) -> _Run:
        """The one generation of a whole-plan (not stepwise) model."""
        ctx = self.context
        prompt = prompt_for(ctx.sim.task, ctx.loaded.prompt_format, ctx.state, constant_facts=ctx.constant_facts)
        return _Run(ctx, prompt)

    def to_user(self, item: PlannedStep | PlanResult) -> PlannedStep | PlanResult:
        """A step or result made on the model's view as the caller gets it: in the user's action and object
        names, and a solved result shortened where the options ask (:meth:`shortened`).

        A result's report replays the mapped plan on the user's own task, so what is
        reported valid is valid for the files the user gave.
        """
        view = self.view
        if isinstance(item, PlannedStep):
            return item if view.renaming is None else replace(item, action=view.action_to_user(item.action))
        if view.renaming is not None:
            actions = [view.action_to_user(a) for a in item.actions]
            report = replay(self.user_sim, actions, self.user_state)
            item = replace(item, actions=actions, report=report, text=self._text_to_user(item.text))
        return self.shortened(item)

    @functools.cached_property
    def user_sim(self) -> Simulator:
        """The simulator of the user's task: the model's own where the model plans it under its names."""
        return self.context.sim if self.view.renaming is None else Simulator(self.task)

    def shortened(self, result: PlanResult) -> PlanResult:
        """``result`` (in the user's names) without the actions its goal does not need, if the options ask
        for that and it is solved; its time includes the shortening."""
        if not (self.context.options.shorten and result.solved):
            return result
        start = time.monotonic()
        steps = shortened_steps(self.user_sim, result.actions, self.user_state)
        if len(steps) == len(result.actions):
            return result
        actions = [action for action, _ in steps]
        timed = len(result.action_times_s) == len(result.actions)
        times = [result.action_times_s[i] for _, i in steps] if timed else []
        report = replay(self.user_sim, actions, self.user_state)
        elapsed = result.total_time_s + time.monotonic() - start
        return replace(
            result,
            actions=actions,
            report=report,
            total_time_s=elapsed,
            action_times_s=times,
            shortened_from=len(result.actions),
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
        return map(self.to_user, items)


def prepare_plan(  # noqa: PLR0913 -- stream_plan's problem arguments
    domain: str | Path | Task,
    problem: str | Path | None,
    loaded: LoadedModel,
    options: _Options,
    initial_state: Iterable[GroundAtom | str] | None = None,
    *,
    any_domain: bool = False,
) -> PreparedPlan:
    """Load the task, find the model's view of it and the state to start from; the plan's clock starts here."""
    if options.max_steps < 0:
        raise GideonError(f"max_steps must be >= 0, got {options.max_steps}")
    task = domain if isinstance(domain, Task) else load_task(domain, problem)
    start = time.monotonic()
    view = model_view(task, loaded, any_domain=any_domain)
    user_state = None if initial_state is None else state_from_atoms(task, initial_state, where="initial_state")
    state = None if user_state is None else view.state_to_model(user_state)
    prune = options.helpful_pruning and view.prune_line
    context = _Context(loaded, Simulator(view.task), state, options, start, view.constant_facts, prune)
    return PreparedPlan(context, view, task, user_state)


prompt_for = build_prompt  # the prompt of a task in a format, from a given state (one definition: prompts.py)


def parse_line(line: str) -> GroundAction | None:
    """One generated line as an action, or ``None`` when it is not one (never raises)."""
    text = line.strip()
    match = _LINE.fullmatch(text)
    if match:
        return GroundAction(match.group(1).lower(), tuple(match.group(2).lower().split()))
    if not text:
        return None
    try:
        actions = parse_plan(text + "\n").actions
    except (PlanSyntaxError, GideonError, RecursionError):
        return None
    return actions[0] if len(actions) == 1 else None


def max_line_chars(task: Task) -> int:
    """Characters in the longest canonical action line of ``task`` (bounds the tokens of one step)."""
    longest = 0
    for schema in task.actions:
        size = len(schema.name) + 3
        for _, typ in schema.parameters:
            size += 1 + max((len(o) for o in task.objects_of(typ)), default=0)
        longest = max(longest, size)
    return longest


@dataclass(frozen=True)
class _Options:
    """What the caller asked of one plan; every generation of a stepwise plan shares it."""

    mode: Mode
    max_steps: int
    temperature: float
    stop_event: threading.Event | None
    time_limit: float | None  # seconds from the run's start
    stop_at_goal: bool
    avoid_loops: bool
    generate: dict[str, Any]  # passed on to ``model.generate``
    anytime: bool = False  # search mode: go on after the first plan for shorter ones (gideon_cd.lm.search)
    helpful_pruning: bool = True  # state mode, a model with a helpful line: choose among the helpful actions
    shorten: bool = False  # a solved plan's result leaves out the actions its goal does not need

    def __post_init__(self) -> None:
        if self.anytime and self.mode != Mode.SEARCH:
            raise GideonError(f"anytime applies to search mode only, not {self.mode} mode")

    @property
    def beams(self) -> int:
        return int(self.generate.get("num_beams", 1) or 1)


def lite_refusal(options: _Options) -> str | None:
    """Why the lite runtime cannot decode with these options (``None``: it can)."""
    if options.mode != Mode.STATE or (options.temperature and options.temperature > 0) or options.generate:
        return (
            "the lite runtime decodes greedily in state mode (and scores in search mode), with no generate "
            "options: load the model with transformers for other modes, sampling or beams"
        )
    return None


def _last(items: Iterator[PlannedStep | PlanResult]) -> PlanResult:
    """Run a plan stream to its end and return its one result."""
    result = None
    for item in items:
        result = item
    assert isinstance(result, PlanResult)
    return result


def _sampling(temperature: float) -> dict[str, Any]:
    """``generate`` settings for ``temperature``: plain sampling above 0, greedy at 0 (model defaults overridden)."""
    if temperature and temperature > 0:
        return {"do_sample": True, "temperature": float(temperature), "top_k": 0, "top_p": 1.0}
    return {"do_sample": False, "temperature": None, "top_k": None, "top_p": None}


@functools.cache
def _generate_hooks():
    """The stopping criterion and streamer classes ``generate`` calls back (transformers is imported on first use)."""
    import torch
    from transformers import StoppingCriteria, StoppingCriteriaList
    from transformers.generation.streamers import BaseStreamer

    class StopWhenRunSays(StoppingCriteria):
        """Ends generation once :meth:`_Run.should_stop` says so (cancelled, timed out, enough lines)."""

        def __init__(self, run: _Run) -> None:
            self.run = run

        def __call__(self, input_ids, scores, **kwargs):
            done = self.run.should_stop(int(input_ids[0, -1]))
            return torch.full((input_ids.shape[0],), done, dtype=torch.bool, device=input_ids.device)

    class TokenStreamer(BaseStreamer):
        """Hands each step's new token ids to the consuming thread; the prompt, sent first, is skipped."""

        def __init__(self, sink: queue.Queue) -> None:
            self.sink = sink
            self.prompt_seen = False

        def put(self, value) -> None:
            if not self.prompt_seen:
                self.prompt_seen = True
                return
            self.sink.put(value.reshape(-1).tolist())

        def end(self) -> None:
            pass

    return StopWhenRunSays, TokenStreamer, StoppingCriteriaList


class _Generation:
    """``model.generate`` in a worker thread; the streamer's token ids reach the caller through :attr:`queue`."""

    def __init__(self) -> None:
        self.queue: queue.Queue = queue.Queue()  # lists of token ids, then None when generate returned
        self.ids: Any = None
        self.error: BaseException | None = None
        self._thread: threading.Thread | None = None

    def start(self, model: Any, inputs: dict[str, Any], kwargs: dict[str, Any]) -> None:
        self._thread = threading.Thread(
            target=self._work, args=(model, inputs, kwargs), name="gideon-cd-generate", daemon=True
        )
        self._thread.start()

    def _work(self, model: Any, inputs: dict[str, Any], kwargs: dict[str, Any]) -> None:
        import torch

        try:
            with torch.inference_mode():
                self.ids = model.generate(**inputs, **kwargs)
        except BaseException as exc:  # handed to the consuming thread
            self.error = exc
        finally:
            self.queue.put(None)

    def tokens(self) -> Iterator[int]:
        """Every streamed token id, until generation ends."""
        while (batch := self.queue.get()) is not None:
            yield from batch

    def join(self) -> None:
        if self._thread is not None:
            self._thread.join()


@dataclass
class _Streamed:
    """What the consumer saw while generation ran: the token ids, and when each action's line was complete."""

    tokens: list[int] = field(default_factory=list)
    times: list[float] = field(default_factory=list)


class _Run:
    """One generation: a worker thread runs ``generate``; this one streams its actions, then builds the result."""

    def __init__(
        self,
        context: _Context,
        prompt: str,
        visited: tuple[State, ...] = (),
        preferred: frozenset[GroundAction] | None = None,
    ):
        from gideon_cd.decoding.vocab import vocab_index

        loaded = context.loaded
        self.loaded, self.sim, self.state, self.prompt = loaded, context.sim, context.state, prompt
        self.options, self.start = context.options, context.start
        self.visited = visited  # the states before this one in a stepwise plan, for loop avoidance
        self.preferred = preferred  # the state's helpful actions, the first action's pruning (state mode)
        self.texts = vocab_index(loaded.tokenizer).texts
        tokenizer = loaded.tokenizer
        self.end_ids = {i for i in (tokenizer.eos_token_id, tokenizer.pad_token_id) if i is not None}
        self.closed = threading.Event()
        self.reason: Status | None = None  # why generation was stopped early, if it was
        self.lines = 0  # lines finished so far (free and grammar modes; counted in the generating thread)

    def run(self) -> Iterator[PlannedStep | PlanResult]:
        self.check_options()
        ids = prompt_ids(self.loaded.tokenizer, self.prompt)
        prompt_len = len(ids)
        generation = self._lite(ids) if is_lite(self.loaded) else self._generate(ids)
        seen = _Streamed()
        try:
            yield from self._stream(generation, seen)
        finally:
            self.closed.set()
            generation.join()
        yield from self._finish(generation, seen, prompt_len)

    def _generate(self, ids: list[int]) -> _Generation:
        """``model.generate`` started in its worker thread, streaming into the returned generation."""
        import torch

        tensor = torch.tensor([ids], device=self.loaded.device)
        inputs = {"input_ids": tensor, "attention_mask": torch.ones_like(tensor)}
        kwargs = self.generate_kwargs(len(ids))
        stop_when, streamer, criteria = _generate_hooks()
        kwargs["logits_processor"] = [*self.processors(len(ids)), *kwargs.get("logits_processor", [])]
        kwargs["stopping_criteria"] = criteria([stop_when(self), *kwargs.get("stopping_criteria", [])])
        generation = _Generation()
        if self.options.beams == 1:
            kwargs["streamer"] = streamer(generation.queue)
        generation.start(self.loaded.model, inputs, kwargs)
        return generation

    def _lite(self, ids: list[int]):
        """Greedy state-mode decoding by the lite runtime (:mod:`gideon_cd.lm.lite`), in this thread."""
        from gideon_cd.lm.lite import LiteGeneration

        return LiteGeneration(self.loaded.model, ids, self.greedy_row())

    def greedy_row(self):
        """This generation's greedy choices under the state constraint, for the lite runtime to feed logits to."""
        from gideon_cd.decoding.constraint import TokenConstraint
        from gideon_cd.decoding.plan_tree import PlanTree
        from gideon_cd.lm.lite import GreedyRow

        opts = self.options
        refusal = lite_refusal(opts)
        if refusal is not None:
            raise GideonError(refusal)
        tree = PlanTree(
            self.sim,
            self.state,
            max_steps=opts.max_steps,
            stop_at_goal=opts.stop_at_goal,
            avoid_loops=opts.avoid_loops,
            visited=self.visited,
            preferred=self.preferred,
        )
        constraint = TokenConstraint(self.loaded.tokenizer)
        return GreedyRow(constraint, tree, self.should_stop, self.max_new_tokens)

    def check_options(self) -> None:
        if self.options.generate.get("num_return_sequences", 1) != 1:
            raise GideonError("plan() returns one plan: num_return_sequences must be 1 (call generate directly)")
        if self.options.mode == Mode.GRAMMAR and self.options.beams > 1:
            raise GideonError("grammar mode cannot follow beam search (its matchers do not reorder); use state mode")

    def processors(self, prompt_len: int) -> list:
        """This mode's logits processors for one row whose generated text starts at ``prompt_len``."""
        opts = self.options
        return make_processors(
            opts.mode,
            self.loaded,
            self.sim,
            initial_state=self.state,
            prompt_length=prompt_len,
            max_steps=opts.max_steps,
            stop_at_goal=opts.stop_at_goal,
            avoid_loops=opts.avoid_loops,
            visited_states=self.visited,
            preferred_actions=self.preferred,
        )

    @property
    def max_new_tokens(self) -> int:
        """Our bound on the generation's length: ``max_steps`` lines of this task's longest action, and EOS."""
        return self.options.max_steps * (max_line_chars(self.sim.task) + 1) + 2

    def generate_kwargs(self, prompt_len: int) -> dict[str, Any]:
        """The caller's ``generate`` options over ours (length bound, pad/EOS, sampling); the caller adds the
        constraint (:meth:`processors`) and the stopping criterion (:meth:`should_stop`)."""
        tokenizer = self.loaded.tokenizer
        return {
            "max_new_tokens": self.max_new_tokens,
            "pad_token_id": pad_token_id(tokenizer),
            "eos_token_id": tokenizer.eos_token_id,
            **_sampling(self.options.temperature),
            **self.options.generate,
        }

    def _text(self, token: int) -> str | None:
        return self.texts[token] if token < len(self.texts) else None

    def _stream(self, generation: _Generation, seen: _Streamed) -> Iterator[PlannedStep]:
        """Yield each action the moment its line is complete; nothing after the first EOS counts."""
        buffer = ""
        for token in generation.tokens():
            if seen.tokens and seen.tokens[-1] in self.end_ids:
                continue  # drain the queue: generation is ending
            seen.tokens.append(token)
            if token in self.end_ids:
                continue
            buffer += self._text(token) or ""
            while "\n" in buffer:
                line, buffer = buffer.split("\n", 1)
                action = parse_line(line)
                if action is not None and len(seen.times) < self.options.max_steps:
                    seen.times.append(time.monotonic() - self.start)
                    yield PlannedStep(len(seen.times) - 1, action, seen.times[-1])

    def _finish(self, generation: _Generation, seen: _Streamed, prompt_len: int) -> Iterator[PlannedStep | PlanResult]:
        """The plan as generated, replayed in the simulator (plus its steps, when beam search streamed none)."""
        if generation.error is not None:
            exc = generation.error
            if isinstance(exc, GideonError):
                raise exc
            raise InternalError(f"generation failed: {type(exc).__name__}: {exc}") from exc
        generated = seen.tokens
        if self.options.beams > 1 or not generated:
            generated = generation.ids[0, prompt_len:].tolist()
        yield from self.finish(generated, seen.times)

    def finish(self, generated: list[int], times: list[float]) -> Iterator[PlannedStep | PlanResult]:
        """The plan in the ``generated`` token ids (those of its actions streamed at ``times``), replayed."""
        cut = next((i for i, t in enumerate(generated) if t in self.end_ids), None)
        text = self._decode(generated if cut is None else generated[:cut])
        lines = text.split("\n")[: text.count("\n")]  # complete lines only
        actions = [a for a in map(parse_line, lines) if a][: self.options.max_steps]
        times = times[: len(actions)]
        now = time.monotonic() - self.start
        if self.options.beams > 1:  # nothing was streamed: yield the steps now
            times = [now] * len(actions)
            for i, action in enumerate(actions):
                yield PlannedStep(i, action, now)
        times += [now] * (len(actions) - len(times))
        report = replay(self.sim, actions, self.state)
        yield PlanResult(
            actions=actions,
            status=self._status(report, cut is not None, len(actions)),
            report=report,
            tokens_generated=len(generated) if cut is None else cut + 1,
            time_to_first_action_s=times[0] if times else None,
            total_time_s=time.monotonic() - self.start,
            action_times_s=times,
            mode=self.options.mode,
            text=text,
            from_state="problem" if self.state is None else "given",
        )

    def _decode(self, body: list[int]) -> str:
        """The text of ``body``: the vocabulary's own token texts in state mode (what the constraint tracked)."""
        if self.options.mode == Mode.STATE and all(self._text(t) is not None for t in body):
            return "".join(self.texts[t] for t in body)
        return self.loaded.tokenizer.decode(body, skip_special_tokens=True)

    def should_stop(self, last_token: int) -> bool:
        """After each token, in the generating thread: count finished lines, and whether to stop now."""
        if self.options.mode != Mode.STATE:
            self.lines += (self._text(last_token) or "").count("\n")
        reason = self.stop_reason()
        if reason is not None and self.reason is None:
            self.reason = reason
        return reason is not None

    def stop_reason(self) -> Status | None:
        opts = self.options
        if self.closed.is_set() or (opts.stop_event is not None and opts.stop_event.is_set()):
            return Status.CANCELLED
        if opts.time_limit is not None and time.monotonic() - self.start > opts.time_limit:
            return Status.TIMEOUT
        if opts.mode != Mode.STATE and self.lines >= opts.max_steps:
            return Status.STEP_LIMIT
        return None

    def _status(self, report: ValidationReport, saw_eos: bool, steps: int) -> Status:
        if report.valid:
            return Status.SOLVED
        if self.reason in (Status.CANCELLED, Status.TIMEOUT):
            return self.reason
        if self.options.mode != Mode.STATE:
            return Status.INVALID
        if report.failure is not None:  # cannot happen with the constraint on; never hide it
            return Status.INVALID
        if steps >= self.options.max_steps or not saw_eos:
            return Status.STEP_LIMIT
        return Status.DEAD_END


class _StepwiseRun:
    """A plan from a ``step``-format model: one generation per action, each prompted with the current state.

    The simulator computes each new state and it becomes the next prompt; in state mode
    every earlier state of the plan is passed to the constraint, so loop avoidance spans
    the whole plan. The plan ends when the goal holds (checked before each call, so the
    model is never asked past it), at a dead end, at ``max_steps``, or (free and grammar
    modes) at the first line that is not an applicable action, which makes it ``invalid``.
    """

    def __init__(self, context: _Context):
        self.context, self.sim, self.options = context, context.sim, context.options
        self.initial = self.sim.initial_state if context.state is None else context.state
        self.state, self.visited = self.initial, [self.initial]  # every state of the plan so far, repeats too
        self.actions: list[GroundAction] = []
        self.times: list[float] = []
        self.texts: list[str] = []
        self.tokens = 0
        self.ended: Status | None = None  # the status a generation ended the plan with, if any
        self.over = False

    def run(self) -> Iterator[PlannedStep | PlanResult]:
        """Plan alone: one ``generate`` call per action."""
        while (step := self.next_step()) is not None:
            planned = self.take(_last(step.run()))
            if planned is not None:
                yield planned
        yield self.result()

    def next_step(self) -> _Run | None:
        """The generation of the next action, from the current state; ``None`` once the plan is over.

        :mod:`gideon_cd.lm.batch` runs the steps of many plans together; whoever runs the
        step hands its result to :meth:`take`.
        """
        opts = self.options
        at_goal = opts.stop_at_goal and self.sim.goal_reached(self.state)
        if self.over or len(self.actions) >= opts.max_steps or at_goal:
            self.over = True
            return None
        limit = opts.time_limit
        remaining = None if limit is None else limit - (time.monotonic() - self.context.start)
        if remaining is not None and remaining <= 0:
            self.ended, self.over = Status.TIMEOUT, True
            return None
        ctx = self.context
        fmt = ctx.loaded.prompt_format
        prompt = prompt_for(ctx.sim.task, fmt, self.state, self.sim, constant_facts=ctx.constant_facts)
        pruned = opts.mode == Mode.STATE and ctx.prune_line
        preferred = helpful_set(self.sim, fmt, self.state) if pruned else None
        step = replace(
            ctx, state=self.state, options=replace(opts, max_steps=1, time_limit=remaining), start=time.monotonic()
        )
        return _Run(step, prompt, tuple(self.visited[:-1]), preferred)  # the states before this one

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
            mode=self.options.mode,
            text="".join(self.texts),
            from_state="problem" if self.context.state is None else "given",
        )

    def _status(self, report: ValidationReport, ended: Status | None) -> Status:
        if report.valid:
            return Status.SOLVED
        if ended is not None:
            return ended
        return Status.STEP_LIMIT if self.options.mode == Mode.STATE else Status.INVALID


def _without_action(status: Status) -> Status:
    """How a plan ends when a generation gave no action short of the goal: its own stop, else invalid text."""
    return status if status in (Status.CANCELLED, Status.TIMEOUT, Status.DEAD_END) else Status.INVALID
