"""``probe``: adapter for the Probe planner (Lipovetzky and Geffner), used by the Gideon paper.

Used when a ``probe`` executable is on ``PATH`` or given with ``executable=``.
Probe is called as ``probe -d DOMAIN -i PROBLEM -o PLANFILE`` on our canonical
re-serialisation; it prints (and writes) upper-case actions, which our plan
parser reads case-insensitively, so the result is the canonical lower-case plan.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.plan_text import parse_plan
from gideon_cd.pddl.task import Task
from gideon_cd.planners.base import PlanFailure, Planner
from gideon_cd.planners.limits import run_limited, task_folder


class ProbePlanner(Planner):
    """Runs a Probe binary; ``executable`` is a path or a command name looked up on PATH."""

    name = "probe"

    def __init__(self, executable: str | Path = "probe") -> None:
        self.executable = str(executable)

    def _resolved(self) -> str | None:
        return shutil.which(self.executable)

    def available(self) -> tuple[bool, str]:
        if self._resolved() is None:
            return False, f"no Probe executable {self.executable!r} found (put 'probe' on PATH or pass its path)"
        return True, ""

    def _plan(self, task: Task, time_limit: float, memory_limit_mb: int, stats: dict) -> list[GroundAction]:
        with task_folder(task, "gideon-probe-") as folder:
            command = [self._resolved(), "-d", "domain.pddl", "-i", "problem.pddl", "-o", "plan.ipc"]
            outcome = run_limited(command, folder, time_limit, memory_limit_mb)
            stats["wall_s"] = round(outcome.wall_s, 3)
            if outcome.timed_out or outcome.returncode in (-24, -9):
                raise PlanFailure("timeout", f"Probe ran out of time ({time_limit:g} s)")
            plan_file = folder / "plan.ipc"
            text = plan_file.read_text() if plan_file.is_file() else _plan_lines(outcome.stdout)
            if not text.strip():
                if "bad_alloc" in outcome.stderr or outcome.returncode in (-6, -11) and "memory" in outcome.stderr:
                    raise PlanFailure("memory", f"Probe ran out of memory ({memory_limit_mb} MB)")
                tail = " | ".join((outcome.stderr or outcome.stdout).strip().splitlines()[-3:])
                raise PlanFailure("crash", f"Probe printed no plan (exit code {outcome.returncode}): {tail}")
            return parse_plan(text).actions


def _plan_lines(stdout: str) -> str:
    """The action lines ``(NAME ARGS)`` of Probe's standard output, in order."""
    return "\n".join(line.strip() for line in stdout.splitlines() if line.strip().startswith("("))
