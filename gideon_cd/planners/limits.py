"""Run an external planner as a subprocess under explicit time and memory limits.

Limits are set with ``setrlimit`` in the child before it starts (address space
and CPU time), and a wall-clock timeout kills the child's whole process group,
so a runaway planner never takes the machine or the pipeline down with it.
"""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from gideon_cd.pddl.task import Task
from gideon_cd.pddl.writer import write_domain, write_problem


@dataclass
class ProcessOutcome:
    returncode: int | None
    stdout: str
    stderr: str
    wall_s: float
    timed_out: bool


def _limiter(time_limit: float, memory_limit_mb: int):
    def apply() -> None:
        os.setsid()
        memory = int(memory_limit_mb) * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (memory, memory))
        cpu = max(1, int(time_limit + 1))
        resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))

    return apply


def run_limited(
    command: list[str], cwd: Path, time_limit: float, memory_limit_mb: int, env: dict | None = None
) -> ProcessOutcome:
    """Run ``command`` in ``cwd``; the wall-clock limit is ``time_limit`` plus a small grace period."""
    start = time.perf_counter()
    proc = subprocess.Popen(
        command,
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_limiter(time_limit, memory_limit_mb),
        env=env,
    )
    try:
        out, err = proc.communicate(timeout=time_limit + 2.0)
        timed_out = False
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        out, err = proc.communicate()
        timed_out = True
    except BaseException:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()
        raise
    return ProcessOutcome(proc.returncode, out or "", err or "", time.perf_counter() - start, timed_out)


@contextmanager
def task_folder(task: Task, prefix: str) -> Iterator[Path]:
    """A temporary folder holding ``domain.pddl`` and ``problem.pddl``: our canonical re-serialisation of ``task``.

    External planners read these instead of the user's files, so quirks some
    parsers reject (``?j -joint``, upper case) never reach them.
    """
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        folder = Path(tmp)
        (folder / "domain.pddl").write_text(write_domain(task))
        (folder / "problem.pddl").write_text(write_problem(task))
        yield folder
