"""``lapkt``: BFWS from the LAPKT toolkit (PyPI ``lapkt``; install with ``pip install 'gideon-cd[lapkt]'``).

LAPKT's command-line runner ``lapkt_cmd.py`` grounds with tarski (which needs
``clingo``) and writes ``plan.ipc``; it gets our canonical re-serialisation and
runs under the same limits as every external planner.
"""

from __future__ import annotations

import shutil
import sys
from importlib.util import find_spec
from pathlib import Path

from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.plan_text import read_plan
from gideon_cd.pddl.task import Task
from gideon_cd.planners.base import PlanFailure, Planner
from gideon_cd.planners.limits import run_limited, task_folder


def runner_path() -> Path | None:
    """LAPKT's ``lapkt_cmd.py`` script, installed beside this Python's executable."""
    candidate = Path(sys.executable).parent / "lapkt_cmd.py"
    if candidate.is_file():
        return candidate
    found = shutil.which("lapkt_cmd.py")  # may be a shell shim (pyenv): only a Python script will do
    if found and Path(found).read_text(errors="replace").startswith("#!") and "python" in open(found).readline():
        return Path(found)
    return None


class LapktPlanner(Planner):
    """LAPKT's ``BFWS`` planner with a ``search_type`` (default ``DUAL-BFWS``)."""

    name = "lapkt"

    def __init__(self, planner: str = "BFWS", search_type: str | None = None) -> None:
        self.planner = planner
        self.search_type = search_type

    def available(self) -> tuple[bool, str]:
        missing = [m for m in ("lapkt", "clingo", "ruamel.yaml") if not _has(m)]
        if missing or runner_path() is None:
            return False, "LAPKT is not installed (pip install 'gideon-cd[lapkt]': lapkt, clingo, ruamel.yaml)"
        return True, ""

    def _plan(self, task: Task, time_limit: float, memory_limit_mb: int, stats: dict) -> list[GroundAction]:
        with task_folder(task, "gideon-lapkt-") as folder:
            command = [sys.executable, str(runner_path()), self.planner, "-d", "domain.pddl", "-p", "problem.pddl"]
            command += ["--plan_file", "plan.ipc"]
            if self.search_type:
                command += ["--search_type", self.search_type]
            outcome = run_limited(command, folder, time_limit, memory_limit_mb)
            stats["wall_s"] = round(outcome.wall_s, 3)
            if outcome.timed_out or outcome.returncode in (-24, -9):
                raise PlanFailure("timeout", f"LAPKT ran out of time ({time_limit:g} s)")
            plan_file = folder / "plan.ipc"
            if plan_file.is_file() and "PLANNER_EXIT_CODE: SUCCESS" in outcome.stdout:
                return read_plan(plan_file).actions
            text = outcome.stdout + outcome.stderr
            if "MemoryError" in text or "bad_alloc" in text:
                raise PlanFailure("memory", f"LAPKT ran out of memory ({memory_limit_mb} MB)")
            if "UNSOLVABLE" in text.upper() and "PLANNER_EXIT_CODE" in text:
                raise PlanFailure("unsolvable", "LAPKT found no plan")
            tail = " | ".join(text.strip().splitlines()[-3:])
            raise PlanFailure("crash", f"LAPKT failed (exit code {outcome.returncode}): {tail}")


def _has(module: str) -> bool:
    try:
        return find_spec(module) is not None
    except (ImportError, ValueError):
        return False
