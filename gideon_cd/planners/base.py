"""The one small planner interface: solve a domain and problem within limits, return a checked plan.

A planner subclass only implements :meth:`Planner._plan`, which returns a list of
ground actions (or raises :class:`PlanFailure` with a status). :meth:`Planner.solve`
does the rest the same way for every planner: loads the task, times the call,
turns every exception into a failure status (never fatal), and replays every
returned plan with our own validator, so an invalid plan is reported as
``"invalid"`` instead of being trusted.
"""

from __future__ import annotations

import os
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

from gideon_cd.errors import GideonError
from gideon_cd.pddl.costs import Number
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import Task, load_task
from gideon_cd.pddl.validate import replay

STATUSES = ("solved", "unsolvable", "timeout", "memory", "crash", "invalid", "unavailable", "step-limit", "dead-end")
"""Why a call ended; ``step-limit`` and ``dead-end`` are a policy's (``random``), not a complete search's."""
DEFAULT_TIME_LIMIT = 60.0
DEFAULT_MEMORY_LIMIT_MB = 2048


@dataclass
class PlannerResult:
    """What one planner call produced: a validated plan, or why there is none."""

    status: str
    plan: list[GroundAction] | None = None
    time_s: float = 0.0
    message: str = ""
    stats: dict = field(default_factory=dict)
    cost: Number | None = None  # a solved plan's cost (Task.plan_cost: its length, unless the task has action costs)

    @property
    def solved(self) -> bool:
        return self.status == "solved"


class PlanFailure(Exception):
    """Raised inside a planner to end a call with a failure ``status`` (one of :data:`STATUSES`)."""

    def __init__(self, status: str, message: str = "") -> None:
        super().__init__(message)
        self.status = status
        self.message = message


class Planner(ABC):
    """Base of every planner; ``name`` is the registry name."""

    name: str = ""

    def available(self) -> tuple[bool, str]:
        """Whether this planner can run here, and if not, why."""
        return True, ""

    def solve(
        self,
        domain: str | os.PathLike | Task,
        problem: str | os.PathLike | None = None,
        time_limit: float = DEFAULT_TIME_LIMIT,
        memory_limit_mb: int = DEFAULT_MEMORY_LIMIT_MB,
    ) -> PlannerResult:
        """Solve the problem: domain and problem file paths, or a loaded :class:`Task` as ``domain``.

        PDDL text is loaded with :func:`gideon_cd.pddl.task.parse_task` first.

        Invalid input (a PDDL file that does not load) raises :class:`GideonError`;
        everything that goes wrong inside the planner becomes a result status.
        """
        start = time.perf_counter()
        ok, why = self.available()
        if not ok:
            return PlannerResult("unavailable", None, 0.0, why)
        task = domain if isinstance(domain, Task) else load_task(domain, problem)
        stats: dict = {}
        left = max(0.0, float(time_limit) - (time.perf_counter() - start))  # reading the files is on the clock too
        try:
            actions = self._plan(task, left, int(memory_limit_mb), stats)
        except PlanFailure as failure:
            return PlannerResult(failure.status, None, time.perf_counter() - start, failure.message, stats)
        except MemoryError:
            return PlannerResult("memory", None, time.perf_counter() - start, "out of memory", stats)
        except GideonError as exc:
            return PlannerResult("crash", None, time.perf_counter() - start, f"planner output: {exc}", stats)
        except Exception as exc:  # a planner bug must not stop a dataset run
            return PlannerResult("crash", None, time.perf_counter() - start, f"{type(exc).__name__}: {exc}", stats)
        elapsed = time.perf_counter() - start
        report = replay(Simulator(task), list(actions))
        if not report.valid:
            why = report.failure.message if report.failure else "goal not reached: " + " ".join(report.unmet_goals)
            return PlannerResult("invalid", None, elapsed, f"plan rejected by the validator: {why}", stats)
        return PlannerResult("solved", list(actions), elapsed, "", stats, report.plan_cost)

    @abstractmethod
    def _plan(self, task: Task, time_limit: float, memory_limit_mb: int, stats: dict) -> list[GroundAction]:
        """Find a plan for ``task`` or raise :class:`PlanFailure`; ``stats`` may collect counters."""
