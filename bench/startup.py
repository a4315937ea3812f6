"""Start-up of ``gideon-cd plan``: wall time from a fresh process to its first printed action.

Each row starts fresh Python processes, one after another, and times (from just
before the start) the first line on stdout and the exit, and takes the process's
CPU time (user + system) from the kernel. CPU time is what this code costs; wall
time is what a user waits, and on a shared machine it includes waiting for a core,
so the ``python3 -c pass`` row, measured in the same run, shows how busy the
machine was. ``gideon-cd plan`` runs the bundled model on the lite runtime
(:mod:`gideon_cd.lm.lite`: numpy, no torch import) by default; the ``--runtime torch``
rows run it through transformers, in the same run. The import rows show each
runtime's floor; the ``--threads`` rows compare a 5-step plan with one and two torch
threads (the choice of :mod:`gideon_cd.commands.threads`).

Runs this checkout (``python3 -m gideon_cd.cli`` with the repository first on
``PYTHONPATH``) with the bundled model, or ``--model DIR``. Prints a table; writes
``bench/results/startup/startup.json`` and ``startup.md``.

    python3 bench/startup.py [--runs 3] [--model DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

from gideon_cd.data.storage import atomic_write_text
from gideon_cd.resources import domains_dir

ROOT = Path(__file__).resolve().parent.parent
RESULTS = Path(__file__).parent / "results" / "startup"
PROBLEM = domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl"


def timed_run(command: list[str], env: dict[str, str]) -> dict:
    """Start ``command``; seconds to its first stdout line and to its exit, its CPU seconds and exit code."""
    start = time.perf_counter()
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, cwd=ROOT)
    first_line = proc.stdout.readline()
    first = time.perf_counter() - start if first_line else None
    proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return {
        "first_output_s": first,
        "exit_s": time.perf_counter() - start,
        "cpu_s": usage.ru_utime + usage.ru_stime,
        "rc": proc.returncode,
    }


def rows_to_run(model: str | None) -> list[tuple[str, list[str]]]:
    """(label, command) of every row; each command prints a line when it is ready."""
    py = sys.executable
    plan = [py, "-m", "gideon_cd.cli", "plan", "joint_bar", str(PROBLEM), *(["--model", model] if model else [])]
    torch5 = [*plan, "--max-steps", "5", "--runtime", "torch", "--threads"]
    return [
        ("python3 -c pass (baseline)", [py, "-c", "print()"]),
        ("gideon-cd --help", [py, "-m", "gideon_cd.cli", "--help"]),
        ("import torch", [py, "-c", "import torch; print()"]),
        (
            "import torch + transformers Qwen2",
            [py, "-c", "import torch; from transformers import Qwen2ForCausalLM; print()"],
        ),
        ("import numpy + tokenizers", [py, "-c", "import numpy, tokenizers; print()"]),
        ("gideon-cd plan (first action)", [*plan, "--max-steps", "1"]),
        ("gideon-cd plan, whole plan", plan),
        ("gideon-cd plan --runtime torch (first)", [*plan, "--max-steps", "1", "--runtime", "torch"]),
        ("gideon-cd plan --runtime torch, whole", [*plan, "--runtime", "torch"]),
        ("plan --runtime torch, 5 steps, 1 thread", [*torch5, "1"]),
        ("plan --runtime torch, 5 steps, 2 threads", [*torch5, "2"]),
    ]


def summarise(label: str, runs: list[dict]) -> dict:
    def median(key: str) -> float | None:
        values = [r[key] for r in runs if r[key] is not None]
        return round(statistics.median(values), 3) if values else None

    return {
        "run": label,
        "runs": len(runs),
        "first_output_median_s": median("first_output_s"),
        "first_output_min_s": min((r["first_output_s"] for r in runs if r["first_output_s"] is not None), default=None),
        "exit_median_s": median("exit_s"),
        "cpu_median_s": median("cpu_s"),
        "exit_codes": sorted({r["rc"] for r in runs}),
        "raw": runs,
    }


COLUMNS = (
    ("first_output_median_s", "first line", 12),
    ("first_output_min_s", "min", 8),
    ("exit_median_s", "exit", 8),
    ("cpu_median_s", "CPU s", 8),
)


def format_table(rows: list[dict]) -> str:
    lines = [f"{'run (medians; seconds)':<44}" + "".join(f"{title:>{w}}" for _, title, w in COLUMNS)]
    for r in rows:
        cells = (f"{'-':>{w}}" if r[k] is None else f"{r[k]:>{w}.2f}" for k, _, w in COLUMNS)
        lines.append(f"{r['run']:<44}" + "".join(cells))
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="fresh processes per row (default 3)")
    parser.add_argument("--model", help="model directory (default: the bundled model)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(":")}
    env.pop("OMP_NUM_THREADS", None)  # the commands' own choice, unless a row passes --threads
    env["HF_HUB_OFFLINE"] = "1"
    load_before = os.getloadavg()
    rows = []
    for label, command in rows_to_run(args.model):
        timed_run(command, env)  # warm the page cache: the rows measure a warm install
        rows.append(summarise(label, [timed_run(command, env) for _ in range(args.runs)]))
        print(format_table(rows[-1:]).splitlines()[1], flush=True)
    table = format_table(rows)
    print("\n" + table)
    record = {
        "command": "python3 " + " ".join([sys.argv[0], *sys.argv[1:]]),
        "model": args.model or "bundled (gideon_cd/lm/default_model)",
        "problem": "joint_bar/examples/problem_00001.pddl, default mode",
        "machine": {
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "load_avg_before": load_before,
            "load_avg_after": os.getloadavg(),
        },
        "rows": rows,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    markdown = (
        f"# Start-up of gideon-cd plan\n\n`{record['command']}`\n\n"
        f"Model: {record['model']}; {record['problem']}. {args.runs} fresh processes a row (after one warm-up), "
        f"medians. Machine: {record['machine']['cpus']} CPUs, load average {load_before} before and "
        f"{record['machine']['load_avg_after']} after (other work was running: wall times include waiting for "
        "a core, CPU times do not).\n\n"
        f"```\n{table}\n```\n"
    )
    atomic_write_text(args.out / "startup.json", json.dumps(record, indent=2) + "\n")
    atomic_write_text(args.out / "startup.md", markdown)
    print(f"wrote {args.out}/startup.json and startup.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
