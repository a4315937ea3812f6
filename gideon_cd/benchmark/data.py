"""The problems a benchmark runs: an Alpaca split as the pipeline writes it.

A split is a JSON array of records ``{"instruction": domain text, "input":
problem text, "output": plan text}``, optionally with ``"domain"`` (the domain's
name) and ``"id"`` (the problem's identity). Every record is checked and its
PDDL loaded before anything runs, so a bad split fails at once, in one line,
with the JSON path of the bad record.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from gideon_cd.data.dataset import read_split
from gideon_cd.errors import GideonError
from gideon_cd.pddl.plan_text import parse_plan
from gideon_cd.pddl.task import Task, parse_task


@dataclass(frozen=True)
class BenchProblem:
    """One problem of the split, with its loaded task and the reference plan's length."""

    id: str
    domain: str
    domain_text: str
    problem_text: str
    reference_steps: int | None
    task: Task

    @property
    def size(self) -> int:
        """The problem's size as the benchmark buckets it: its objects, the domain's constants not counted."""
        return len(self.task.objects) - len(self.task.domain_constants)


def problem_id(record: dict) -> str:
    """The record's ``id``, or a stable hash of its domain and problem text when it has none."""
    if isinstance(record.get("id"), str) and record["id"]:
        return record["id"]
    digest = hashlib.sha256((record["instruction"] + "\0" + record["input"]).encode()).hexdigest()
    return digest[:16]


def load_split(path: str | Path, limit: int | None = None) -> list[BenchProblem]:
    """Read and check the split at ``path``; ``limit`` keeps the first N records."""
    name = str(path)
    records = read_split(path, "test split")
    if limit is not None:
        records = records[:limit]
    problems: list[BenchProblem] = []
    seen: dict[str, int] = {}
    for index, record in enumerate(records):
        where = f"$[{index}]"
        pid = problem_id(record)
        if pid in seen:
            raise GideonError(f"duplicate problem (same id as $[{seen[pid]}])", file=name, json_path=where)
        seen[pid] = index
        try:
            task = parse_task(record["instruction"], record["input"])
        except GideonError as exc:
            raise GideonError(f"cannot load the record's PDDL: {exc}", file=name, json_path=where) from None
        problems.append(
            BenchProblem(
                id=pid,
                domain=record.get("domain") or task.domain_name,
                domain_text=record["instruction"],
                problem_text=record["input"],
                reference_steps=_reference_steps(record["output"]),
                task=task,
            )
        )
    if not problems:
        raise GideonError("the split has no records", file=name, json_path="$")
    return problems


def _reference_steps(output: str) -> int | None:
    """Length of the record's reference plan, ``None`` when it is not a plan."""
    try:
        return len(parse_plan(output).steps) if output.strip() else None
    except GideonError:
        return None
