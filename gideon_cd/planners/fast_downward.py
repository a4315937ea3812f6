"""``fast-downward`` (alias ``lama-first``): Fast Downward from the ``up-fast-downward`` wheel.

It gets our canonical re-serialisation of the domain and problem (so quirks such
as ``?j -joint`` never reach its translator), runs in a temporary folder under
its own overall limits plus ``setrlimit``, and its ``sas_plan`` is parsed with our
plan parser (the base class then validates it).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.plan_text import read_plan
from gideon_cd.pddl.task import Task
from gideon_cd.planners.base import PlanFailure, Planner
from gideon_cd.planners.limits import run_limited, task_folder

# Fast Downward's driver exit codes (driver/returncodes.py); a component killed by a signal
# passes it on as 256 - signal (SIGXCPU from the CPU limit: 232, SIGKILL: 247).
_UNSOLVABLE = {10, 11, 12}
_MEMORY = {20, 22, 24}
_TIMEOUT = {21, 23, 232, -24}
_PLAN_FOUND = {0, 1, 2, 3}


def driver_path() -> Path | None:
    """The ``fast-downward.py`` driver shipped by ``up-fast-downward``, if installed."""
    try:
        import up_fast_downward
    except ImportError:
        return None
    path = Path(up_fast_downward.__file__).resolve().parent / "downward" / "fast-downward.py"
    return path if path.is_file() else None


_EXPANDED = re.compile(r"Expanded (\d+) state")


class FastDownwardPlanner(Planner):
    """Fast Downward with an alias (default ``lama-first``) or explicit search arguments."""

    name = "fast-downward"

    def __init__(self, alias: str = "lama-first", search: list[str] | None = None) -> None:
        self.alias = alias
        self.search = search

    def available(self) -> tuple[bool, str]:
        if driver_path() is None:
            return False, "Fast Downward is not installed (pip install up-fast-downward)"
        return True, ""

    def _plan(self, task: Task, time_limit: float, memory_limit_mb: int, stats: dict) -> list[GroundAction]:
        driver = driver_path()
        with task_folder(task, "gideon-fd-") as folder:
            limits = [f"--overall-time-limit={max(1, int(time_limit))}s", f"--overall-memory-limit={memory_limit_mb}M"]
            config = ["--search", *self.search] if self.search else []
            alias = [] if self.search else ["--alias", self.alias]
            command = [sys.executable, str(driver), *limits, *alias, "domain.pddl", "problem.pddl", *config]
            outcome = run_limited(command, folder, time_limit, memory_limit_mb + 256)
            stats["wall_s"] = round(outcome.wall_s, 3)
            expanded = _EXPANDED.findall(outcome.stdout or "")
            if expanded:
                stats["expanded"] = int(expanded[-1])  # the search's own count, as its log says it
            code = outcome.returncode
            plan_file = folder / "sas_plan"
            if plan_file.is_file() and code in _PLAN_FOUND:
                return read_plan(plan_file).actions
            tail = (outcome.stderr or outcome.stdout).strip().splitlines()[-3:]
            detail = f"exit code {code}: " + " | ".join(tail)
            if outcome.timed_out or code in _TIMEOUT:
                raise PlanFailure("timeout", f"Fast Downward ran out of time ({time_limit:g} s)")
            if code in _MEMORY or "MemoryError" in outcome.stderr or "bad_alloc" in outcome.stderr:
                raise PlanFailure("memory", f"Fast Downward ran out of memory ({memory_limit_mb} MB)")
            if code in _UNSOLVABLE:
                raise PlanFailure("unsolvable", "Fast Downward proved the task unsolvable")
            raise PlanFailure("crash", "Fast Downward failed, " + detail)
