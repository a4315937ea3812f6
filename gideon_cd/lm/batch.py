"""``plan_many()`` and ``stream_plan_many()``: many problems planned together, their rows decoded in one batch.

- Stepwise (``step`` format) models: each round, the next-step prompt of every active
  plan is left-padded into one batch (with its attention mask) and one ``generate``
  call writes every row's next action. Each row keeps its own logits processors (its
  simulator, state and visited states, exactly those :func:`~gideon_cd.lm.planning.plan`
  would build) and its own stopping rule (its newline, EOS, its length bound, its
  time limit), so a row ends where it would alone. When a plan ends, the next
  problem takes its row in the next round (continuous refill). On the lite runtime
  (:mod:`gideon_cd.lm.lite`) a round is one :class:`~gideon_cd.lm.lite.LiteRows`
  call instead, which also keeps each plan's key/value cache between its steps, so a
  step prompt re-reads only what it does not share with the step before.
- Whole-plan models (``compact``, ``gideon``): problems are generated in groups of
  ``batch_size``, one ``generate`` call a group (a group lasts as long as its longest
  plan; ``generate`` cannot take new rows midway).
- Search mode runs problem by problem: each expansion already scores all of a node's
  candidate actions in one batched forward pass, and searches over different problems
  branch apart at once, so rows of different problems would rarely share a call.
  Beam search (``num_beams`` > 1) also runs problem by problem.

Greedy decoding (``temperature`` 0) gives the plans that :func:`plan` gives one
problem at a time: padded positions are masked out of attention and positions count
from each row's first real token, so only float rounding differs, and the tests
check that the argmax choices agree (``tests/lm/test_batch.py``). Sampling draws
differ from the serial ones (one random stream serves the whole batch). Timings are
each plan's own: its clock starts when it enters the batch, so its ``total_time_s``
includes the time its rows shared with the others'. ``time_limit`` and ``max_steps``
apply to each plan; ``stop_event`` cancels them all.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Hashable, Iterable, Iterator
from pathlib import Path
from typing import Any

from gideon_cd.decoding.modes import DEFAULT_MODE, Mode, check_mode
from gideon_cd.errors import GideonError, InternalError
from gideon_cd.lm.generation import GenerationRun
from gideon_cd.lm.loading import LoadedModel, is_lite, lite_request_refusal, pad_token_id, planning_model
from gideon_cd.lm.options import PlanOptions
from gideon_cd.lm.planning import PreparedPlan, prepare_plan
from gideon_cd.lm.prompts import prompt_ids
from gideon_cd.lm.results import PlannedStep, PlanResult, last_result
from gideon_cd.lm.stepwise import StepwiseRun
from gideon_cd.lm.workers import default_workers
from gideon_cd.pddl.task import Task

DEFAULT_BATCH_SIZE = 32  # rows decoded together: the best plans per CPU second in bench/results/plan_many/

ProblemSpec = Task | tuple[str | Path, str | Path]  # a loaded task, or (domain file, problem file)
Event = tuple[int, PlannedStep | PlanResult | GideonError]  # (the problem's index in the input, what happened)


def plan_many(
    problems: Iterable[ProblemSpec],
    model: Any = None,
    mode: Mode | str = DEFAULT_MODE,
    *,
    options: PlanOptions | None = None,
    stop_event: threading.Event | None = None,
    batch_size: int = DEFAULT_BATCH_SIZE,
    return_exceptions: bool = False,
    workers: int | None = None,
    **overrides: Any,
) -> list[PlanResult | GideonError]:
    """Plan every problem, ``batch_size`` rows decoded together; the results in input order.

    The options (``options`` and keyword overrides of its fields, other keywords for ``model.generate``)
    are :func:`~gideon_cd.lm.planning.plan`'s, for every problem alike (``shorten`` on by default, as
    there); ``stop_event`` cancels every plan.
    ``return_exceptions``: a problem that cannot be planned (a file that does not
    parse, a domain the model does not know: a :class:`GideonError`) gets its error in
    its place instead of raising (a failure of the model itself still raises).
    ``workers`` > 1: the problems are shared among that many processes, one core each
    (:mod:`gideon_cd.lm.workers`); ``None``: :func:`~gideon_cd.lm.workers.default_workers` (a model
    folder or ``None`` on the lite runtime: a worker a core, for every 16 problems a worker; else 1).
    """
    chosen = (options or PlanOptions()).merged(overrides, shorten=True)
    results: dict[int, PlanResult | GideonError] = {}
    events = stream_plan_many(
        problems,
        model,
        mode,
        options=chosen,
        stop_event=stop_event,
        batch_size=batch_size,
        return_exceptions=return_exceptions,
        workers=workers,
    )
    for index, item in events:
        if not isinstance(item, PlannedStep):
            results[index] = item
    return [results[i] for i in range(len(results))]


def stream_plan_many(
    problems: Iterable[ProblemSpec],
    model: Any = None,
    mode: Mode | str = DEFAULT_MODE,
    *,
    options: PlanOptions | None = None,
    stop_event: threading.Event | None = None,
    batch_size: int = DEFAULT_BATCH_SIZE,
    return_exceptions: bool = False,
    workers: int | None = None,
    **overrides: Any,
) -> Iterator[Event]:
    """Yield ``(index, item)`` events: ``index`` is the problem's position in ``problems``, ``item`` a
    :class:`PlannedStep` as soon as its round ends, or its one :class:`PlanResult` after its steps
    (with ``return_exceptions``, a :class:`GideonError` instead). Events of different problems
    interleave; each problem's come in order. ``problems`` is read lazily, as rows free up.
    The arguments are :func:`plan_many`'s (``shorten`` off by default, as in
    :func:`~gideon_cd.lm.planning.stream_plan`, and so is ``restart_search``). A row whose walk ends short
    of the goal hands over to the fallback search alone, in this thread, before the next round
    (:meth:`~gideon_cd.lm.planning.PreparedPlan.completed`): the other rows wait meanwhile.
    """
    mode = check_mode(mode)
    if batch_size < 1 or (workers is not None and workers < 1):
        raise GideonError(f"batch_size and workers must be >= 1, got {batch_size} and {workers}")
    chosen = (options or PlanOptions()).merged(overrides, shorten=False)
    workers = default_workers(problems, model, mode, chosen) if workers is None else workers
    if workers > 1:
        from gideon_cd.lm.workers import stream_in_workers

        setup = {"mode": mode, "options": chosen, "batch_size": batch_size, "return_exceptions": return_exceptions}
        yield from stream_in_workers(problems, model, workers, stop_event, setup)
        return
    loaded = planning_model(model, mode, chosen)  # a folder or None: the lite runtime where it gives the same plans
    chosen.check(mode)
    prepared = _Preparing(problems, loaded, mode, chosen, stop_event, return_exceptions)
    yield from _planned(prepared, batch_size)


def _planned(prepared: _Preparing, batch_size: int) -> Iterator[Event]:
    """Every prepared problem planned the way its mode and model allow: in rounds, in groups, or one by one."""
    loaded, mode, options = prepared.loaded, prepared.mode, prepared.options
    if mode == Mode.SEARCH or options.beams > 1:
        yield from _one_by_one(prepared)
    elif is_lite(loaded) and (refusal := lite_request_refusal(mode, options)) is not None:
        raise GideonError(refusal)
    elif loaded.prompt_format in _stepwise_formats():
        yield from _stepwise_rounds(prepared, batch_size)
    else:
        yield from _whole_plan_groups(prepared, batch_size)


def _stepwise_formats() -> frozenset[str]:
    from gideon_cd.lm.prompts import STEPWISE_FORMATS

    return STEPWISE_FORMATS


class _Preparing:
    """The input problems, each made ready to plan (its clock started) when it is taken."""

    def __init__(  # the one planning call's parts, as stream_plan_many holds them
        self,
        problems: Iterable[ProblemSpec],
        loaded: LoadedModel,
        mode: Mode,
        options: PlanOptions,
        stop_event: threading.Event | None,
        keep_errors: bool,
    ):
        self._problems = enumerate(problems)
        self.loaded, self.mode, self.options, self.stop_event = loaded, mode, options, stop_event
        self.keep_errors = keep_errors
        self.errors: list[Event] = []  # problems that could not be prepared, not yielded yet

    def next(self) -> tuple[int, PreparedPlan] | None:
        """The next problem that could be prepared (``None`` when none is left); the others go to :attr:`errors`."""
        for index, spec in self._problems:
            try:
                domain, problem = (spec, None) if isinstance(spec, Task) else spec
                return index, prepare_plan(
                    domain, problem, self.loaded, self.mode, self.options, stop_event=self.stop_event
                )
            except GideonError as exc:
                if not self.keep_errors:
                    raise
                self.errors.append((index, exc))
        return None

    def pop_errors(self) -> list[Event]:
        errors, self.errors = self.errors, []
        return errors


def _one_by_one(prepared: _Preparing) -> Iterator[Event]:
    while (taken := prepared.next()) is not None:
        yield from prepared.pop_errors()
        index, plan = taken
        try:
            for item in plan.in_user_names(plan.items()):
                yield index, item
        except GideonError as exc:
            if not prepared.keep_errors or isinstance(exc, InternalError):
                raise
            yield index, exc
    yield from prepared.pop_errors()


def _stepwise_rounds(prepared: _Preparing, batch_size: int) -> Iterator[Event]:
    """Rounds of one ``generate`` call over the next step of every active plan, refilled as plans end."""
    active: list[tuple[int, PreparedPlan, StepwiseRun]] = []
    exhausted = False
    lite = _lite_rows(prepared.loaded)  # the lite runtime keeps each plan's cache from one step to the next
    while True:
        steps: list[tuple[int, PreparedPlan, StepwiseRun, GenerationRun]] = []
        while len(steps) < batch_size and (active or not exhausted):
            if not active:
                taken = prepared.next()
                yield from prepared.pop_errors()
                if taken is None:
                    exhausted = True
                    continue
                active.append((*taken, StepwiseRun(taken[1].context)))
            index, plan, run = active.pop(0)
            step = run.next_step()
            if step is None:
                if lite is not None:
                    lite.release(index)
                for item in plan.completed(run.result()):
                    yield index, item
            else:
                steps.append((index, plan, run, step))
        if not steps:
            return
        results = generate_rows([s[3] for s in steps], lite, [s[0] for s in steps])
        for (index, plan, run, _), result in zip(steps, results):
            planned = run.take(result)
            if planned is not None:
                yield index, plan.to_user(planned)
            active.append((index, plan, run))


def _lite_rows(loaded: LoadedModel):
    if not is_lite(loaded):
        return None
    from gideon_cd.lm.lite import LiteRows

    return LiteRows(loaded.model)


def _whole_plan_groups(prepared: _Preparing, batch_size: int) -> Iterator[Event]:
    """One ``generate`` call per group of ``batch_size`` problems; each plan's steps, then its result."""
    while True:
        group: list[tuple[int, PreparedPlan, GenerationRun]] = []
        while len(group) < batch_size and (taken := prepared.next()) is not None:
            group.append((*taken, taken[1].whole_plan_run()))
        yield from prepared.pop_errors()
        if not group:
            return
        for (index, plan, _), result in zip(group, generate_rows([g[2] for g in group])):
            for i, action in enumerate(result.actions):
                yield index, plan.to_user(PlannedStep(i, action, result.action_times_s[i]))
            for item in plan.completed(result):
                yield index, item


def generate_rows(runs: list[GenerationRun], lite: Any = None, keys: list[Hashable] | None = None) -> list[PlanResult]:
    """One ``generate`` call for ``runs`` (one row each, left-padded): each row's result as its run alone gives it.

    All runs share one model and the caller's ``generate`` options; each row has its own
    logits processors and stopping rule (:class:`_Rows`), and its own length bound. On
    the lite runtime the rows are decoded together by ``lite`` (a
    :class:`~gideon_cd.lm.lite.LiteRows`, which keeps the caches of the rows named by
    ``keys`` for their next call; none: new rows).
    """
    for run in runs:
        run.check_options()
    loaded = runs[0].loaded
    encoded = [prompt_ids(loaded.tokenizer, run.prompt) for run in runs]  # as plan() and training tokenize it
    if is_lite(loaded):
        from gideon_cd.lm.lite import LiteRows

        rows = [run.greedy_row() for run in runs]
        try:
            tokens = (lite or LiteRows(loaded.model)).decode(encoded, rows, keys)
        except Exception as exc:
            raise InternalError(f"generation failed: {type(exc).__name__}: {exc}") from exc
        return [last_result(run.finish(row_tokens, [])) for run, row_tokens in zip(runs, tokens)]
    import torch

    width = max(len(ids) for ids in encoded)
    pad = pad_token_id(loaded.tokenizer)
    input_ids = torch.tensor([[pad] * (width - len(ids)) + ids for ids in encoded], device=loaded.device)
    mask = torch.tensor([[0] * (width - len(ids)) + [1] * len(ids) for ids in encoded], device=loaded.device)
    row_kwargs = [run.generate_kwargs(width) for run in runs]
    kwargs = dict(row_kwargs[0])
    bounds = [int(k["max_new_tokens"]) for k in row_kwargs]
    kwargs["max_new_tokens"] = max(bounds)
    processor_class, criterion_class, criteria = _batch_hooks()
    rows = _Rows(runs, width, bounds)
    kwargs["logits_processor"] = [processor_class(rows), *kwargs.get("logits_processor", [])]
    kwargs["stopping_criteria"] = criteria([criterion_class(rows), *kwargs.get("stopping_criteria", [])])
    try:
        with torch.inference_mode():
            ids = loaded.model.generate(input_ids=input_ids, attention_mask=mask, **kwargs)
    except GideonError:
        raise
    except Exception as exc:
        raise InternalError(f"generation failed: {type(exc).__name__}: {exc}") from exc
    generated = ids[:, width:].tolist()
    return [
        last_result(run.finish(tokens[: len(tokens) if ended is None else ended], []))
        for run, tokens, ended in zip(runs, generated, rows.ended)
    ]


class _Rows:
    """The rows of one batched ``generate`` call: each one's processors, and how many tokens it generated."""

    def __init__(self, runs: list[GenerationRun], width: int, bounds: list[int]) -> None:
        self.runs, self.width, self.bounds = runs, width, bounds
        self.processors = [run.processors(width) for run in runs]
        self.ended: list[int | None] = [None] * len(runs)  # tokens generated when the row ended (its last included)
        self.end_ids = runs[0].end_ids

    def constrain(self, input_ids, scores):
        """Each unfinished row's scores through its own processors (a finished row only gets padding)."""
        if not any(self.processors):
            return scores
        out = scores.clone()
        for row, processors in enumerate(self.processors):
            if self.ended[row] is not None or not processors:
                continue
            ids, row_scores = input_ids[row : row + 1], out[row : row + 1]
            for processor in processors:
                row_scores = processor(ids, row_scores)
            out[row : row + 1] = row_scores
        return out

    def stop(self, input_ids) -> list[bool]:
        """After each token: which rows are done (EOS or PAD, their run's own stop, or their length bound)."""
        generated = input_ids.shape[1] - self.width
        last = input_ids[:, -1].tolist()
        for row, run in enumerate(self.runs):
            if self.ended[row] is not None:
                continue
            stop = run.should_stop(last[row])
            if stop or last[row] in self.end_ids or generated >= self.bounds[row]:
                self.ended[row] = generated
        return [e is not None for e in self.ended]


@functools.cache
def _batch_hooks():
    """The logits processor and stopping criterion classes over :class:`_Rows` (transformers imported on first use)."""
    import torch
    from transformers import LogitsProcessor, StoppingCriteria, StoppingCriteriaList

    class RowProcessors(LogitsProcessor):
        def __init__(self, rows: _Rows) -> None:
            self.rows = rows

        def __call__(self, input_ids, scores):
            return self.rows.constrain(input_ids, scores)

    class RowStops(StoppingCriteria):
        def __init__(self, rows: _Rows) -> None:
            self.rows = rows

        def __call__(self, input_ids, scores, **kwargs):
            return torch.tensor(self.rows.stop(input_ids), dtype=torch.bool, device=input_ids.device)

    return RowProcessors, RowStops, StoppingCriteriaList
