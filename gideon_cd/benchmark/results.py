"""``results.jsonl``: one line per problem and solver, appended durably, read back to resume.

Each line is written with flush and fsync as soon as its run ends, so a killed
benchmark loses at most the line being written. On reopening, a truncated last
line (no newline, or not JSON) is cut off and its run is redone; any other bad
line is an error, since it means the file was edited or belongs to something else.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from gideon_cd.data.storage import JsonLines
from gideon_cd.errors import GideonError


@dataclass
class ResultRow:
    """The outcome of one solver on one problem."""

    problem_id: str
    domain: str
    solver: str
    kind: str  # "model" | "planner"
    status: str  # the solver's own status, or "error" when it raised
    valid: bool  # the solver finished with a plan and our validator accepted it
    steps: int  # actions in the plan it returned (0 when none)
    time_s: float  # wall time of the call, measured by the benchmark
    model: str | None = None
    mode: str | None = None
    train_step: int | None = None
    first_action_s: float | None = None
    tokens: int | None = None
    reference_steps: int | None = None  # length of the split's own plan for this problem
    nodes: int | None = None  # states expanded: search mode's count, or a planner's own where it reports one
    size: int | None = None  # objects of the problem, the domain's constants not counted (BenchProblem.size)
    executable_steps: int = 0
    goal_reached: bool = False
    failure: str | None = None  # why our validator rejected the plan
    solver_time_s: float | None = None  # the time the solver reported itself
    val_valid: bool | None = None  # VAL's verdict; None when VAL was not run
    val_message: str | None = None
    message: str = ""
    plan: str = ""  # the plan as canonical text
    text: str | None = None  # a model's own text, when it differs from ``plan``
    written_steps: int | None = None  # a model's (or no-model walk's) plan as written, before shortening
    cost: float | None = None  # a valid plan's cost (Task.plan_cost: its steps, unless the task has action costs)

    @property
    def key(self) -> tuple[str, str]:
        return (self.problem_id, self.solver)

    @classmethod
    def from_dict(cls, data: Any) -> ResultRow:
        """The row a results line holds; TypeError when ``data`` is no JSON object or lacks a field."""
        if not isinstance(data, dict):
            raise TypeError(f"{json.dumps(data)[:40]} is no JSON object")
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


class ResultsLog:
    """The append-only results file of one benchmark directory."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.rows: dict[tuple[str, str], ResultRow] = {}
        self._lines = JsonLines(self.path)
        for number, data in self._lines.read(strict=True):
            try:
                row = ResultRow.from_dict(data)
                self.rows[row.key] = row  # TypeError too where a key field is no string (unhashable)
            except (ValueError, TypeError) as exc:
                raise GideonError(f"not a results line ({exc})", file=str(self.path), line=number) from None
        self.dropped_partial_line = self._lines.torn
        self._lines.cut_torn_tail()

    def __contains__(self, key: tuple[str, str]) -> bool:
        return key in self.rows

    def append(self, row: ResultRow) -> None:
        """Write ``row`` as one line and make sure it reached the disk before returning."""
        self._lines.append(asdict(row))
        self.rows[row.key] = row
