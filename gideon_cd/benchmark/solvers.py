"""Run one solver on one problem and score what it returned, the same way for every solver.

A run counts as valid only when the solver says it finished (status
``solved``) within the time limit *and* our validator, replaying the plan from
the initial state, accepts every step and the goal. Replay stops at the first
inapplicable action, so a plan that reaches the goal through an inapplicable
action is invalid. Timeouts, dead ends, crashes and errors are failures and stay
in every denominator.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

from gideon_cd.benchmark.data import BenchProblem
from gideon_cd.benchmark.results import ResultRow
from gideon_cd.benchmark.val import run_val
from gideon_cd.decoding.modes import MODES, check_mode
from gideon_cd.errors import GideonError
from gideon_cd.lm.options import PlanOptions
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.plan_text import format_plan, parse_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.validate import ValidationReport, replay

SOLVED = "solved"
ANYTIME = "search+anytime"  # a benchmark mode: search that goes on for shorter plans until the time limit


def check_bench_mode(label: str) -> str:
    """``label`` as a benchmark mode: a decoding mode, or :data:`ANYTIME`; anything else is a GideonError."""
    if label == ANYTIME:
        return label
    try:
        return str(check_mode(label))
    except GideonError:
        raise GideonError(f"unknown benchmark mode {label!r}; choose from {', '.join((*MODES, ANYTIME))}") from None


def plan_options(label: str) -> tuple[str, bool]:
    """The planner's mode and its ``anytime`` flag for a benchmark mode."""
    return ("search", True) if label == ANYTIME else (check_bench_mode(label), False)


@dataclass(frozen=True)
class RunSettings:
    """What every solver gets alike."""

    time_limit: float = 60.0
    memory_limit_mb: int = 2048
    max_steps: int = 200
    temperature: float = 0.0
    validate_exe: str | None = None  # VAL's Validate, when it is to be consulted
    shorten: bool = True  # models' and no-model walks' plans as plan() gives them (shortened), not as written

    def planner_options(self, anytime: bool = False) -> PlanOptions:
        """The options a model plans every problem with (``anytime``: the benchmark's :data:`ANYTIME` mode)."""
        return PlanOptions(
            max_steps=self.max_steps,
            temperature=self.temperature,
            time_limit=self.time_limit,
            anytime=anytime,
            shorten=self.shorten,
            fallback=None,  # the model's own plans; plan()'s default, its search fallback included: bench/scale.py
        )


@dataclass(frozen=True)
class ModelRun:
    """What a model's result rows are labelled with: the solver's name, the model's label and its training step."""

    solver: str
    model_label: str
    train_step: int | None = None


def score_plan(problem: BenchProblem, actions: list[GroundAction]) -> ValidationReport:
    """Replay ``actions`` from the problem's initial state with our validator."""
    return replay(Simulator(problem.task), list(actions))


def finish_row(
    row: ResultRow,
    problem: BenchProblem,
    actions: list[GroundAction] | None,
    settings: RunSettings,
    syntax_error: str | None = None,
) -> ResultRow:
    """Fill in validity (ours and VAL's) for the plan a solver returned, and apply the time limit.

    ``syntax_error`` says the solver's text was not a plan as a whole (then only
    ``actions``, the lines that were actions, are replayed, and the run is invalid).
    """
    actions = list(actions or [])
    if row.time_s > settings.time_limit and row.status == SOLVED:
        row.message = (
            row.message + "; " if row.message else ""
        ) + f"finished after the {settings.time_limit:g} s limit"
        row.status = "timeout"
    report = score_plan(problem, actions)
    row.steps = len(actions)
    row.reference_steps = problem.reference_steps
    row.size = problem.size
    row.executable_steps = report.executable_steps
    row.goal_reached = report.goal_reached
    row.failure = _why(report) if not report.valid else syntax_error
    row.valid = row.status == SOLVED and report.valid and syntax_error is None
    row.cost = report.plan_cost if row.valid else None
    row.plan = format_plan(actions)
    if settings.validate_exe and actions and syntax_error is None:
        verdict = run_val(settings.validate_exe, problem.domain_text, problem.problem_text, row.plan)
        row.val_valid, row.val_message = verdict.valid, verdict.message
    return row


def _why(report: ValidationReport) -> str:
    if report.failure is not None:
        return f"step {report.failure.step} {report.failure.action}: {report.failure.message}"
    if not report.plan_length:
        return "no plan"
    return "goal not reached; unmet: " + " ".join(report.unmet_goals)


def _timed(row: ResultRow, call):
    """Run one solver call, recording its wall time in ``row``; a GideonError becomes the row's message."""
    start = time.perf_counter()
    try:
        return call()
    except GideonError as exc:
        row.message = str(exc)
        return None
    finally:
        row.time_s = time.perf_counter() - start


def run_model(problem: BenchProblem, loaded, mode: str, run: ModelRun, settings: RunSettings) -> ResultRow:
    """Plan ``problem`` with an already loaded model in ``mode``, alone (:func:`run_model_many` batches them)."""
    return next(run_model_many([problem], loaded, mode, run, settings, batch_size=1))


def run_model_many(
    problems: Sequence[BenchProblem],
    loaded,
    mode: str,
    run: ModelRun,
    settings: RunSettings,
    batch_size: int,
    workers: int = 1,
) -> Iterator[ResultRow]:
    """Plan ``problems`` with :func:`gideon_cd.lm.batch.stream_plan_many`, ``batch_size`` rows decoded together
    in each of ``workers`` processes; each row as soon as its plan ends (not in input order). ``mode`` is a
    benchmark mode (:func:`check_bench_mode`).

    A row's ``time_s`` is its plan's own time from when it entered the batch (time it shared
    with the other rows included), so the time limit applies to each plan as it would alone.
    A problem that cannot be planned (a :class:`GideonError`) gets an ``error`` row with the message.
    """
    from gideon_cd.lm.batch import stream_plan_many
    from gideon_cd.lm.results import PlannedStep

    planner_mode, anytime = plan_options(mode)
    events = stream_plan_many(
        [p.task for p in problems],
        loaded,
        planner_mode,
        options=settings.planner_options(anytime),
        batch_size=batch_size,
        return_exceptions=True,
        workers=workers,
    )
    for index, item in events:
        if not isinstance(item, PlannedStep):
            yield _model_row(problems[index], item, mode, run, settings)


def _model_row(problem: BenchProblem, result, mode: str, run: ModelRun, settings: RunSettings) -> ResultRow:
    """The result row of one model plan (``result`` a PlanResult, or the GideonError it raised)."""
    row = ResultRow(problem.id, problem.domain, run.solver, "model", "error", False, 0, 0.0)
    row.model, row.mode, row.train_step = run.model_label, mode, run.train_step
    if isinstance(result, GideonError):
        row.message = str(result)
        return finish_row(row, problem, None, settings)
    row.time_s = result.total_time_s
    row.status = result.status
    row.solver_time_s = result.total_time_s
    row.first_action_s = result.time_to_first_action_s
    row.tokens = result.tokens_generated
    row.nodes = result.search.nodes_expanded if result.search is not None else None
    actions, syntax_error = model_plan(result)
    row.written_steps = len(actions)
    if syntax_error is None and result.shortened_from is not None:  # the text is the plan as written
        actions = list(result.actions)
    row = finish_row(row, problem, actions, settings, syntax_error)
    if result.text != row.plan:
        row.text = result.text
    return row


def model_plan(result) -> tuple[list[GroundAction], str | None]:
    """The plan in a model's text, read strictly: every line must be an action (as VAL would require).

    ``plan()`` itself skips lines that are not actions; here such a line, or an
    unfinished last line, makes the plan invalid. The actions are those of the
    complete lines, as ``plan()`` read them when the text is not a plan.
    """
    complete, _, rest = result.text.rpartition("\n")
    if not complete.strip() and not rest.strip():
        return list(result.actions), None
    if complete.strip():
        try:
            actions = parse_plan(complete + "\n").actions
        except GideonError as exc:
            return list(result.actions), f"line {exc.line}: {exc.message}" if exc.line else exc.message
    else:
        actions = []
    if rest.strip():
        return actions, f"unfinished last line {rest.strip()[:40]!r}"
    return actions, None


def run_planner(problem: BenchProblem, planner, settings: RunSettings) -> ResultRow:
    """Solve ``problem`` with a classical planner (a :class:`gideon_cd.planners.base.Planner`)."""
    row = ResultRow(problem.id, problem.domain, planner.name, "planner", "error", False, 0, 0.0)
    result = _timed(
        row,
        lambda: planner.solve(problem.task, time_limit=settings.time_limit, memory_limit_mb=settings.memory_limit_mb),
    )
    if result is None:
        return finish_row(row, problem, None, settings)
    row.status = result.status
    row.solver_time_s = result.time_s
    row.message = result.message
    row.nodes = result.stats.get("expanded")
    row.written_steps = result.stats.get("written")  # a no-model walk's length before shortening
    actions = list(result.plan or [])
    # A classical planner hands over the whole plan at once: its first action comes when it ends.
    row.first_action_s = row.time_s if actions else None
    return finish_row(row, problem, actions, settings)
