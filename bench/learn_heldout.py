"""A learned model (``gideon-cd learn``) on problems it was not given, beside Fast Downward lama-first.

Usage (what produced bench/results/learn/ferry_heldout.json; see bench/results/learn/notes.md)::

    python3 bench/learn_heldout.py DK DOMAIN PROBLEM... --time-limit 30 --out bench/results/learn/ferry_heldout.json

Each problem is planned with the model in state mode (plan shortened, as ``gideon-cd plan --shorten``
gives it) and in search mode, and solved by lama-first, each under the same time limit on one
thread. It prints one row a problem and the totals: solved, and the median plan length against
lama-first's where both solved.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import gideon_cd
from gideon_cd.data.storage import atomic_write_json
from gideon_cd.planners import get_planner

SOLVERS = (  # (row key, mode, plan() options): the default, the model alone, search mode
    ("default", "state", {}),
    ("model alone", "state", {"fallback": None}),
    ("search", "search", {}),
)
KEYS = tuple(key for key, _, _ in SOLVERS) + ("lama-first",)


def run(model: str, domain: Path, problem: Path, time_limit: float) -> dict:
    """One problem's row: each solver's status, length and seconds."""
    row: dict = {"problem": problem.name}
    for key, mode, options in SOLVERS:
        started = time.perf_counter()
        result = gideon_cd.plan(
            str(domain), str(problem), model=model, mode=mode, time_limit=time_limit, max_steps=5000, **options
        )
        seconds = time.perf_counter() - started
        solved = result.solved and result.report.valid
        row[key] = {
            "status": str(result.status),
            "length": len(result.actions) if solved else None,
            "s": round(seconds, 2),
            "found_by": str(result.found_by) if result.found_by else None,
        }
    fd = get_planner("fast-downward").solve(domain, problem, time_limit=time_limit)
    row["lama-first"] = {"status": fd.status, "length": len(fd.plan) if fd.solved else None, "s": round(fd.time_s, 2)}
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument("domain", type=Path)
    parser.add_argument("problems", type=Path, nargs="+")
    parser.add_argument("--time-limit", type=float, default=30.0)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    rows = []
    print(f"{'problem':10} " + " ".join(f"{key:>16}" for key in KEYS))
    for problem in args.problems:
        row = run(args.model, args.domain, problem, args.time_limit)
        rows.append(row)
        cells = [f"{row[k]['status']}:{row[k]['length'] or '-'}" for k in KEYS]
        print(f"{row['problem']:10} " + " ".join(f"{c:>16}" for c in cells), flush=True)
    totals = {}
    for key in KEYS:
        ratios = [
            r[key]["length"] / r["lama-first"]["length"] for r in rows if r[key]["length"] and r["lama-first"]["length"]
        ]
        totals[key] = {
            "solved": sum(r[key]["length"] is not None for r in rows),
            "median_length_vs_lama": round(statistics.median(ratios), 3) if ratios else None,
        }
        print(
            f"{key}: {totals[key]['solved']}/{len(rows)} solved, "
            f"median length {totals[key]['median_length_vs_lama']}x lama-first"
        )
    if args.out:
        atomic_write_json(
            args.out, {"model": args.model, "time_limit": args.time_limit, "rows": rows, "totals": totals}
        )


if __name__ == "__main__":
    main()
