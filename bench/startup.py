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

Runs the installed package (``python3 -m gideon_cd.cli``; installed editable, that is
this checkout) with the bundled model, or ``--model DIR``. Prints a table; writes
``bench/results/startup/startup.json`` and ``startup.md``.

    python3 bench/startup.py [--runs 3] [--model DIR]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
from pathlib import Path

from common import RESULTS, command_line, run_timed, text_table, write_results

from gideon_cd.resources import domains_dir

PROBLEM = domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl"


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
    ("first_output_median_s", "first line", 12, ".2f"),
    ("first_output_min_s", "min", 8, ".2f"),
    ("exit_median_s", "exit", 8, ".2f"),
    ("cpu_median_s", "CPU s", 8, ".2f"),
)


def format_table(rows: list[dict]) -> str:
    return text_table(rows, ("run (medians; seconds)", 44), COLUMNS)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="fresh processes per row (default 3)")
    parser.add_argument("--model", help="model directory (default: the bundled model)")
    parser.add_argument("--out", type=Path, default=RESULTS / "startup")
    args = parser.parse_args()
    env = dict(os.environ)
    env.pop("OMP_NUM_THREADS", None)  # the commands' own choice, unless a row passes --threads
    env["HF_HUB_OFFLINE"] = "1"
    load_before = os.getloadavg()
    rows = []
    for label, command in rows_to_run(args.model):
        run_timed(command, env)  # warm the page cache: the rows measure a warm install
        rows.append(summarise(label, [run_timed(command, env) for _ in range(args.runs)]))
        print(format_table(rows[-1:]).splitlines()[1], flush=True)
    table = format_table(rows)
    print("\n" + table)
    record = {
        "command": command_line(),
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
    markdown = (
        f"# Start-up of gideon-cd plan\n\n`{record['command']}`\n\n"
        f"Model: {record['model']}; {record['problem']}. {args.runs} fresh processes a row (after one warm-up), "
        f"medians. Machine: {record['machine']['cpus']} CPUs, load average {load_before} before and "
        f"{record['machine']['load_avg_after']} after (other work was running: wall times include waiting for "
        "a core, CPU times do not).\n\n"
        f"```\n{table}\n```\n"
    )
    write_results(args.out, {"startup.json": record, "startup.md": markdown})
    print(f"wrote {args.out}/startup.json and startup.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
