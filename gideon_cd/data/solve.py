"""Solve a folder of problems in parallel: ``<stem>.plan`` per solved problem, failures logged, resumable.

A plan file is written atomically only once our validator accepted it, so a plan
on disk is always complete and valid; a rerun skips every problem that already
has one. Failures go to ``OUT/solve.log`` (one JSON line each) and the counts.
"""

from __future__ import annotations

import os
from pathlib import Path

from gideon_cd.data.executors import SolveJob, make_executor
from gideon_cd.data.progress import progress_bar
from gideon_cd.data.storage import JsonLines, atomic_write_text
from gideon_cd.pddl.source import Source
from gideon_cd.planners.registry import get_planner


def solve_folder(
    domain: Path,
    problems: Path,
    out: Path,
    planner: str = "fast-downward",
    time_limit: float = 60.0,
    memory_limit_mb: int = 2048,
    workers: int = 0,
    progress: bool = True,
) -> dict[str, int]:
    """Solve every ``*.pddl`` in ``problems``; returns counts per status plus ``skipped`` and ``failed``."""
    get_planner(planner)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = sorted(Path(problems).glob("*.pddl"))
    todo = [f for f in files if not (out / f"{f.stem}.plan").is_file()]
    counts: dict[str, int] = {"skipped": len(files) - len(todo), "failed": 0}
    if not todo:
        return counts
    domain_text = Source.from_file(domain, "domain").text  # a regular file of UTF-8 text, 16 MiB at most
    n = max(1, workers or os.cpu_count() or 1)
    executor = make_executor("process", min(n, len(todo)))
    pending = iter(todo)
    inflight: dict = {}
    try:
        with progress_bar(progress) as bar, JsonLines(out / "solve.log") as log:
            task = bar.add_task("solve", total=len(todo))
            while True:
                while len(inflight) < 2 * n:
                    problem = next(pending, None)
                    if problem is None:
                        break
                    text = Source.from_file(problem, "problem").text
                    job = SolveJob(planner, domain_text, text, time_limit, memory_limit_mb)
                    inflight[executor.submit(job)] = problem
                if not inflight:
                    break
                for handle, result in executor.wait(inflight):
                    problem = inflight.pop(handle)
                    status = result.status
                    counts[status] = counts.get(status, 0) + 1
                    if status == "solved":
                        atomic_write_text(out / f"{problem.stem}.plan", result.plan)
                    else:
                        counts["failed"] += 1
                        log.append({"problem": str(problem), "status": status, "message": result.message})
                    bar.update(task, advance=1, description=f"solve ({counts['failed']} failed)")
    except BaseException:
        executor.close(cancel=True)
        raise
    executor.close()
    return counts
