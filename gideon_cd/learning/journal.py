"""The learning run's record: one fsynced JSON line per event in ``DK/learning/journal.jsonl``.

Every example tried, every problem drawn (solved, duplicate, unsolved or goal-less), every
stage finished, the training plan and every run's start and stop is a line, written once the
work it records is done. A rerun reads the lines back and goes on from there: nothing recorded
is done twice, and a run killed at any moment loses at most the item it was working on.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from gideon_cd.data.storage import JsonLines


class LearnJournal:
    """The journal of one model folder's learning (see the module docstring)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.entries: list[dict[str, Any]] = [e for e in JsonLines(path).entries() if "event" in e]
        self._lines = JsonLines(path)

    def append(self, event: str, **fields: Any) -> dict[str, Any]:
        entry = {"event": event, **fields, "time": round(time.time(), 1)}
        self._lines.append(entry)
        self.entries.append(entry)
        return entry

    def close(self) -> None:
        self._lines.close()

    def of(self, event: str) -> list[dict[str, Any]]:
        return [e for e in self.entries if e["event"] == event]

    def stage_done(self, stage: str) -> dict[str, Any] | None:
        """The ``stage`` line of ``stage``, once it is finished."""
        return next((e for e in self.entries if e["event"] == "stage" and e["stage"] == stage), None)

    def examples(self) -> dict[int, dict[str, Any]]:
        """The examples tried, by their index among the examples."""
        return {e["index"]: e for e in self.of("example")}

    def problems(self) -> list[dict[str, Any]]:
        """The problems drawn, in the order drawn."""
        return self.of("problem")

    def train_plan(self) -> dict[str, Any] | None:
        plans = self.of("train-plan")
        return plans[-1] if plans else None

    def runs(self) -> list[dict[str, Any]]:
        return self.of("run")
