"""The ``gideon-cd`` unified-planning engine: a ``OneshotPlanner`` and a ``PlanValidator`` in one class.

UP's factory keys engines by name, so one name (``gideon-cd``) serving both
``OneshotPlanner(name=...)`` and ``PlanValidator(name=...)`` is one class with both
mixins. Engine parameters (``params={...}``): ``mode`` (free, grammar, state, search),
``model`` (a model directory or hub id; default the bundled model), ``time_limit``
(seconds, default 60: :data:`~gideon_cd.lm.options.DEFAULT_TIME_LIMIT`; ``solve(timeout=...)`` may
shorten it), ``fallback`` (state mode: where the model's walk ends short of the goal, the builtin
h_FF search plans on; ``"none"``: the model alone), ``max_steps``, ``max_nodes`` and
``anytime`` (search mode: search on for shorter plans until the time limit; a plan
proven shortest is ``SOLVED_OPTIMALLY``), ``temperature`` and ``any_domain`` (plan a
domain the model was not trained on anyway), and the other :class:`~gideon_cd.lm.options.PlanOptions`
fields in :data:`PARAMETERS` (``shorten`` on by default, as ``plan()`` has it). A problem outside
:meth:`GideonEngine.supported_kind`, one whose written PDDL gideon-cd cannot read, or
a domain the model does not know gets UP's ``UNSUPPORTED_PROBLEM`` with the reason in
its log messages; a bad parameter (an unknown mode, a model that cannot be loaded)
raises :class:`~gideon_cd.errors.GideonError`, and an unknown one a ``TypeError``.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable
from typing import IO, Any

from unified_planning.engines import (
    Engine,
    FailedValidationReason,
    LogLevel,
    LogMessage,
    PlanGenerationResult,
    PlanGenerationResultStatus,
    ValidationResult,
    ValidationResultStatus,
)
from unified_planning.engines.mixins import OneshotPlannerMixin, PlanValidatorMixin
from unified_planning.model import ProblemKind
from unified_planning.model.problem_kind_versioning import LATEST_PROBLEM_KIND_VERSION
from unified_planning.plans import PlanKind

from gideon_cd.decoding.modes import DEFAULT_MODE, check_mode
from gideon_cd.errors import GideonError, InternalError, PDDLError
from gideon_cd.lm.options import PlanOptions
from gideon_cd.lm.planning import PlanResult, Status, stream_plan
from gideon_cd.lm.recognition import UnknownDomainError
from gideon_cd.pddl.validate import validate_text
from gideon_cd.up import ENGINE_NAME
from gideon_cd.up.translate import UPTask

# What the simulator implements (gideon_cd.pddl.source.SUPPORTED_REQUIREMENTS), in UP's words.
SUPPORTED_FEATURES = {
    "PROBLEM_CLASS": ("ACTION_BASED",),
    "TYPING": ("FLAT_TYPING", "HIERARCHICAL_TYPING"),
    "CONDITIONS_KIND": (
        "NEGATIVE_CONDITIONS",
        "DISJUNCTIVE_CONDITIONS",
        "EQUALITIES",
        "EXISTENTIAL_CONDITIONS",
        "UNIVERSAL_CONDITIONS",
    ),
    "EFFECTS_KIND": ("CONDITIONAL_EFFECTS", "FORALL_EFFECTS"),
}
_STATUS = {
    Status.SOLVED: PlanGenerationResultStatus.SOLVED_SATISFICING,
    Status.TIMEOUT: PlanGenerationResultStatus.TIMEOUT,
}  # every other way a plan ends (dead end, step or node limit, invalid text) proves nothing: UNSOLVABLE_INCOMPLETELY


class GideonEngine(Engine, OneshotPlannerMixin, PlanValidatorMixin):
    """gideon-cd's planner (an LM writes the plan under the simulator's constraint) and validator, for UP."""

    def __init__(self, mode: str = str(DEFAULT_MODE), model: Any = None, **params: Any) -> None:
        """``params``: UP's engine parameters other than ``mode`` and ``model``, the :data:`PARAMETERS`."""
        unknown = sorted(set(params) - set(PARAMETERS))
        if unknown:
            raise TypeError(
                f"unknown gideon-cd engine parameter(s) {', '.join(unknown)}; "
                f"known: mode, model, {', '.join(PARAMETERS)}"
            )
        Engine.__init__(self)
        OneshotPlannerMixin.__init__(self)
        PlanValidatorMixin.__init__(self)
        self.mode = check_mode(mode)
        self.model = model
        given = {name: PARAMETERS[name](value) for name, value in params.items()}
        self.options = dataclasses.replace(PlanOptions(shorten=True), **given)  # shortened by default, as plan()

    @property
    def name(self) -> str:
        return ENGINE_NAME

    @staticmethod
    def supported_kind() -> ProblemKind:
        kind = ProblemKind(version=LATEST_PROBLEM_KIND_VERSION)
        for group, features in SUPPORTED_FEATURES.items():
            for feature in features:
                getattr(kind, f"set_{group.lower()}")(feature)
        return kind

    @staticmethod
    def supports(problem_kind: ProblemKind) -> bool:
        return problem_kind <= GideonEngine.supported_kind()

    @staticmethod
    def supports_plan(plan_kind: PlanKind) -> bool:
        return plan_kind == PlanKind.SEQUENTIAL_PLAN

    # ------------------------------------------------------------ OneshotPlanner

    def _solve(
        self,
        problem: Any,
        heuristic: Callable[[Any], float | None] | None = None,
        timeout: float | None = None,
        output_stream: IO[str] | None = None,
    ) -> PlanGenerationResult:
        if heuristic is not None:
            warnings.warn("gideon-cd ignores the heuristic: the model scores the actions", stacklevel=3)
        refused = self._refusal(problem)
        if refused is not None:
            return self._plan_result(PlanGenerationResultStatus.UNSUPPORTED_PROBLEM, None, refused)
        try:
            up_task = UPTask(problem)
            result = self._plan(up_task, self._limit(timeout), output_stream)
        except (UnknownDomainError, PDDLError) as exc:
            return self._plan_result(PlanGenerationResultStatus.UNSUPPORTED_PROBLEM, None, str(exc))
        except InternalError as exc:
            return self._plan_result(PlanGenerationResultStatus.INTERNAL_ERROR, None, str(exc))
        status = _STATUS.get(result.status, PlanGenerationResultStatus.UNSOLVABLE_INCOMPLETELY)
        if result.solved and result.search is not None and result.search.shortest:
            status = PlanGenerationResultStatus.SOLVED_OPTIMALLY  # no action costs here: shortest is optimal
        plan = up_task.sequential_plan(result.actions) if result.solved else None
        message = None if result.solved else f"{result.status}: {result.report.summary()}"
        return self._plan_result(status, plan, message, _metrics(result))

    def _plan(self, up_task: UPTask, time_limit: float | None, output_stream: IO[str] | None) -> PlanResult:
        """Run gideon-cd's planner on the written task; each action goes to ``output_stream`` as it is planned
        (as written: the plan returned is shortened unless the engine's ``shorten`` is off)."""
        result = None
        restart = self.options.restart_search
        restart = output_stream is None if restart is None else restart  # nothing streamed: the plan is whole
        options = dataclasses.replace(self.options, time_limit=time_limit, restart_search=restart)
        for item in stream_plan(up_task.task, None, model=self.model, mode=self.mode, options=options):
            if isinstance(item, PlanResult):
                result = item
            elif output_stream is not None:
                output_stream.write(f"{item.action}\n")
        if result is None:
            raise InternalError("the planner ended without a result")
        return result

    def _limit(self, timeout: float | None) -> float | None:
        """The tighter of the engine's ``time_limit`` and this call's ``timeout``."""
        limits = [t for t in (self.options.time_limit, timeout) if t is not None]
        return min(limits) if limits else None

    def _plan_result(
        self, status: PlanGenerationResultStatus, plan: Any, message: str | None, metrics: dict[str, str] | None = None
    ) -> PlanGenerationResult:
        level = LogLevel.INFO if status != PlanGenerationResultStatus.UNSUPPORTED_PROBLEM else LogLevel.ERROR
        logs = None if message is None else [LogMessage(level, message)]
        return PlanGenerationResult(status, plan, self.name, metrics=metrics, log_messages=logs)

    def _refusal(self, problem: Any) -> str | None:
        """Why gideon-cd cannot take ``problem`` (reached when UP's own check is skipped or only warns), or None."""
        kind = problem.kind
        if self.supports(kind):
            return None
        unsupported = sorted(set(kind.features) - set(self.supported_kind().features))
        return f"gideon-cd does not support the problem features {', '.join(unsupported)}"

    # ------------------------------------------------------------ PlanValidator

    def _validate(self, problem: Any, plan: Any) -> ValidationResult:
        refused = self._refusal(problem)
        if refused is None and not self.supports_plan(plan.kind):
            refused = f"gideon-cd validates sequential plans, not {plan.kind.name}"
        if refused is not None:
            return ValidationResult(ValidationResultStatus.UNKNOWN, self.name, [LogMessage(LogLevel.ERROR, refused)])
        try:
            up_task = UPTask(problem)
        except GideonError as exc:
            return ValidationResult(ValidationResultStatus.UNKNOWN, self.name, [LogMessage(LogLevel.ERROR, str(exc))])
        report = validate_text(up_task.task, None, up_task.plan_text(plan))
        logs = [LogMessage(LogLevel.INFO, report.summary())]
        if report.valid:
            return ValidationResult(ValidationResultStatus.VALID, self.name, logs)
        if report.failure is not None:
            return ValidationResult(
                ValidationResultStatus.INVALID,
                self.name,
                logs,
                reason=FailedValidationReason.INAPPLICABLE_ACTION,
                inapplicable_action=plan.actions[report.failure.step - 1],
            )
        return ValidationResult(
            ValidationResultStatus.INVALID, self.name, logs, reason=FailedValidationReason.UNSATISFIED_GOALS
        )


def _metrics(result: PlanResult) -> dict[str, str]:
    """What UP's ``metrics`` can carry of a gideon-cd result (UP wants strings)."""
    metrics = {
        "engine_internal_time": str(result.total_time_s),
        "gideon_status": str(result.status),
        "mode": str(result.mode),
        "steps": str(len(result.actions)),
        # the actions as written and streamed, before shortening left some out
        "written_steps": str(result.shortened_from if result.shortened_from is not None else len(result.actions)),
        "tokens_generated": str(result.tokens_generated),
    }
    if result.found_by is not None:  # which part found the plan: model, model+search or search
        metrics["found_by"] = str(result.found_by)
    return metrics


def _flag(value: Any) -> bool:
    """A boolean engine parameter: UP may hand it over as a string ("true", "False")."""
    return value if isinstance(value, bool) else str(value).lower() == "true"


def _seconds(value: Any) -> float | None:
    return None if value is None else float(value)


def _count(value: Any) -> int | None:
    return None if value is None else int(value)


def _fallback(value: Any) -> str | None:
    """The ``fallback`` parameter: a search's name, or ``None`` / ``"none"`` for the model alone."""
    return None if value is None or str(value).lower() == "none" else str(value)


PARAMETERS: dict[str, Callable[[Any], Any]] = {  # engine parameter -> its PlanOptions value from what UP passes
    "time_limit": _seconds,  # seconds; solve(timeout=...) may shorten it
    "max_steps": int,
    "max_nodes": int,
    "temperature": float,
    "any_domain": _flag,
    "anytime": _flag,
    "shorten": _flag,  # the plan returned leaves out the actions its goal does not need, as plan()
    "stop_at_goal": _flag,
    "avoid_loops": _flag,
    "helpful_pruning": _flag,
    "max_grounding": _count,
    "fallback": _fallback,
    "restart_search": _flag,
}
