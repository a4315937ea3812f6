"""Replay a plan in the simulator and report the first failure precisely.

Semantics follow VAL: a plan is valid when every step is a known action over
declared objects of the right types, each precondition holds in the state the
step is applied to, and the goal holds after the last step. The report gives the
plan's length and its cost (:meth:`~gideon_cd.pddl.task.Task.plan_cost`: the
length, unless the task has action costs).
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from typing import Any

from gideon_cd.errors import PDDLError
from gideon_cd.pddl.costs import Number
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.plan_text import PlanStep, parse_plan, read_plan
from gideon_cd.pddl.simulator import Simulator, State
from gideon_cd.pddl.task import Task, load_task, parse_task


@dataclass(frozen=True)
class StepFailure:
    """Why step ``step`` (1-based) could not be executed."""

    step: int
    action: str
    kind: str  # unknown-action | wrong-arity | unknown-object | wrong-type | precondition | undefined-cost
    message: str
    false_preconditions: tuple[str, ...] = ()
    line: int | None = None
    column: int | None = None


@dataclass(frozen=True)
class ValidationReport:
    """A replayed plan: whether it is valid, its length, how far it ran and why it stopped.

    ``plan_cost`` is the cost of the steps that ran (the plan's cost, when it is valid); ``action_costs``
    whether that counts the task's action costs (else each step costs 1).
    """

    valid: bool
    plan_length: int
    executable_steps: int
    goal_reached: bool
    unmet_goals: tuple[str, ...]
    failure: StepFailure | None = None
    plan_cost: Number = 0
    action_costs: bool = False
    final_state: State | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data.pop("final_state")
        return data

    def summary(self) -> str:
        if self.valid:
            return f"valid plan of {self.plan_length} steps" + (f", cost {self.plan_cost}" if self.action_costs else "")
        if self.failure:
            return f"invalid: step {self.failure.step} {self.failure.action}: {self.failure.message}"
        return f"invalid: goal not reached after {self.plan_length} steps; unmet: {' '.join(self.unmet_goals)}"


def check_step(sim: Simulator, state: State, action: GroundAction, number: int) -> StepFailure | None:
    """The reason ``action`` cannot be applied in ``state``, or ``None`` only when its precondition holds."""
    task = sim.task
    schema = task.action_by_name.get(action.name)
    text = str(action)
    if schema is None:
        return StepFailure(number, text, "unknown-action", f"unknown action '{action.name}'")
    if len(action.args) != len(schema.parameters):
        return StepFailure(
            number,
            text,
            "wrong-arity",
            f"'{action.name}' takes {len(schema.parameters)} arguments, got {len(action.args)}",
        )
    for position, (arg, (param, typ)) in enumerate(zip(action.args, schema.parameters), 1):
        if arg not in task.objects:
            return StepFailure(number, text, "unknown-object", f"unknown object '{arg}' (argument {position})")
        if arg not in sim.typed_objects(typ):
            return StepFailure(
                number,
                text,
                "wrong-type",
                f"argument {position} ({param}) must be of type {typ}, '{arg}' is a {task.objects[arg]}",
            )
    if sim.holds(schema.precondition, state, sim.binding(action)):
        return None
    false = tuple(sim.false_preconditions(state, action))
    # Fail closed: a false precondition is a failure even if no single conjunct can be named.
    message = "precondition false: " + " ".join(false) if false else "precondition false"
    return StepFailure(number, text, "precondition", message, false_preconditions=false)


def replay(sim: Simulator, steps: list[PlanStep] | list[GroundAction], state: State | None = None) -> ValidationReport:
    """Execute ``steps`` from ``state`` (default: the initial state) and report."""
    state = sim.initial_state if state is None else state
    costs = sim.task.action_costs
    executed = 0
    cost: Number = 0
    failure = None
    for number, step in enumerate(steps, 1):
        action = step.action if isinstance(step, PlanStep) else step
        failure = check_step(sim, state, action, number)
        if failure is None and costs:
            try:
                cost += sim.task.action_cost(action)
            except PDDLError as exc:
                failure = StepFailure(number, str(action), "undefined-cost", exc.message)
        if failure is not None:
            if isinstance(step, PlanStep):
                failure = StepFailure(**{**asdict(failure), "line": step.line, "column": step.column})
            break
        state = sim.apply(state, action, check=False)
        executed += 1
    reached = failure is None and sim.goal_reached(state)
    return ValidationReport(
        valid=reached,
        plan_length=len(steps),
        executable_steps=executed,
        goal_reached=reached,
        unmet_goals=tuple(sim.unmet_goals(state)),
        failure=failure,
        plan_cost=cost if costs else executed,
        action_costs=costs,
        final_state=state,
    )


def validate(
    domain: str | os.PathLike | Task, problem: str | os.PathLike | None = None, plan: str | os.PathLike | None = None
) -> ValidationReport:
    """Validate the plan *file* ``plan`` for the domain and problem *files* (paths).

    ``domain`` may also be an already loaded :class:`Task` (then ``problem`` is
    ``None``). PDDL and plans given as text go to :func:`validate_text`.
    """
    task = domain if isinstance(domain, Task) else load_task(domain, _required(problem, "problem"))
    parsed = read_plan(_required(plan, "plan"))
    return replay(Simulator(task), list(parsed.steps))


def validate_text(domain: str | Task, problem: str | None = None, plan: str = "") -> ValidationReport:
    """Validate plan *text* for domain and problem PDDL *text* (or a loaded :class:`Task` and ``None``).

    Errors name ``<domain>``, ``<problem>`` and ``<plan>`` with a line and column.
    """
    task = domain if isinstance(domain, Task) else parse_task(domain, _required(problem, "problem"))
    return replay(Simulator(task), list(parse_plan(plan).steps))


def _required(value, what: str):
    if value is None:
        raise TypeError(f"give the {what} (only a loaded Task as the domain makes the problem optional)")
    return value
