"""External planners' subprocesses under limits: wall clock (the whole process group), memory,
and the canonical task files they read.

Each planner's statuses under these limits (Fast Downward's timeout and memory) are checked in
``tests/planners/test_planners.py``.
"""

from __future__ import annotations

import os
import signal
import sys

from gideon_cd.pddl.task import load_task
from gideon_cd.planners.limits import run_limited, task_folder
from gideon_cd.resources import domain_path


def test_output_exit_status_and_folder_are_the_childs(tmp_path):
    outcome = run_limited(["sh", "-c", "pwd; echo oops >&2; exit 3"], tmp_path, time_limit=10, memory_limit_mb=512)
    assert (outcome.returncode, outcome.stdout, outcome.stderr) == (3, f"{tmp_path}\n", "oops\n")
    assert not outcome.timed_out and outcome.wall_s > 0


def test_past_the_wall_clock_the_whole_process_group_is_killed(tmp_path):
    # The child waits on a grandchild; both must go, or a runaway planner's helpers would live on.
    script = "sleep 60 & echo $! > grandchild; wait"
    outcome = run_limited(["sh", "-c", script], tmp_path, time_limit=0.1, memory_limit_mb=512)
    assert outcome.timed_out and outcome.returncode == -signal.SIGKILL
    grandchild = int((tmp_path / "grandchild").read_text())
    try:
        os.kill(grandchild, 0)
        alive = _is_running(grandchild)
    except ProcessLookupError:
        alive = False
    assert not alive


def _is_running(pid: int) -> bool:
    """A pid that still exists may be a zombie waiting for its reaper: that one has ended."""
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().split(") ", 1)[1][0] != "Z"
    except FileNotFoundError:
        return False


def test_memory_is_limited(tmp_path):
    grab = "b = bytearray(1 << 30)"
    hog = run_limited([sys.executable, "-c", grab], tmp_path, time_limit=10, memory_limit_mb=256)
    assert hog.returncode != 0 and "MemoryError" in hog.stderr


def test_the_task_folder_holds_a_reloadable_copy_and_goes_away():
    domain = domain_path("blocksworld")
    task = load_task(domain, domain.parent / "examples" / "problem_00001.pddl")
    with task_folder(task, "gideon-test-") as folder:
        assert folder.name.startswith("gideon-test-")
        again = load_task(folder / "domain.pddl", folder / "problem.pddl")
        assert (again.init, again.goal, again.objects) == (task.init, task.goal, task.objects)
    assert not folder.exists()
