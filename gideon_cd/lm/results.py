"""What a plan yields: a :class:`PlannedStep` per action as it is written, then one :class:`PlanResult`.

The one definition of a plan's outcome for every way to plan (:mod:`gideon_cd.lm.planning`,
:mod:`gideon_cd.lm.batch`, :mod:`gideon_cd.lm.search`, the service and the CLI).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Any

from gideon_cd.decoding.modes import DEFAULT_MODE, Mode
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.plan_text import format_plan
from gideon_cd.pddl.validate import ValidationReport

if TYPE_CHECKING:
    from gideon_cd.lm.search import SearchStats


class Status(StrEnum):
    """Why a plan ended; members are their own names as strings (``Status.SOLVED == "solved"``)."""

    SOLVED = "solved"  # the goal holds after the last action, every action applicable
    DEAD_END = "dead-end"  # state mode: no applicable action left (loop avoidance included), or no way to the goal
    STEP_LIMIT = "step-limit"  # max_steps actions written without reaching the goal
    INVALID = "invalid"  # free or grammar mode: a line that is not an applicable action, or no goal
    CANCELLED = "cancelled"  # stop_event, or the consumer closed the stream
    TIMEOUT = "timeout"  # time_limit ran out
    UNSOLVABLE = "unsolvable"  # search mode: no plan within max_steps; the fallback: none from the start at all
    NODE_LIMIT = "node-limit"  # search mode: max_nodes nodes expanded without reaching the goal
    STALLED = "stalled"  # state mode with a fallback: its h_FF stopped improving or its pace was too slow (Progress)


STATUSES: tuple[Status, ...] = tuple(Status)


class FoundBy(StrEnum):
    """Which part of the planner found a solved plan (:attr:`PlanResult.found_by`)."""

    MODEL = "model"  # the model wrote all of it (every mode)
    MODEL_AND_SEARCH = "model+search"  # the model's walk, then the fallback search from where it ended
    SEARCH = "search"  # the fallback search alone (the walk wrote nothing, or ended at a dead end: from the start)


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
    found_by: FoundBy | None = None  # a solved plan: which part found it; None: not solved
    search_steps: int | None = None  # of the actions written, those the fallback search added; None: no search ran
    settled_steps: int = 0  # the last actions, already as short as shortening makes them (the search's, shortened
    # before they streamed): the plan's own shortening need not try them again while the ones before stay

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
            "found_by": None if self.found_by is None else str(self.found_by),
            "search_steps": self.search_steps,
        }


def last_result(items: Iterator[PlannedStep | PlanResult]) -> PlanResult:
    """Run a plan stream to its end and return its one result."""
    result = None
    for item in items:
        result = item
    assert isinstance(result, PlanResult)
    return result
