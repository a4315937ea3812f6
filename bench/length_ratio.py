"""Each model solver's plan lengths in a ``gideon-cd bench`` run as ratios to a baseline planner's, problem by problem.

Usage (what wrote bench/results/search_anytime/length_ratio.md)::

    python3 bench/length_ratio.py bench/results/search_anytime --baseline fast-downward

Two comparisons, each over the problems where both plans are non-empty and valid per our
validator: against the baseline's plans found within the time limit (its valid rows), and
against every plan the baseline returned, also those it finished after the limit (the
benchmark counts them as timeouts; Fast Downward's lama-first plan does not depend on how
long it was given, only whether it finished). The model's plan must be valid in both.
Writes ``length_ratio.json`` and ``length_ratio.md`` beside ``results.jsonl``.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from common import markdown_table, write_results

from gideon_cd.benchmark.results import ResultRow, ResultsLog

WITHIN = 1.1  # the target: plan length at most 1.1x Fast Downward's


def returned_a_plan(row: ResultRow) -> bool:
    """A non-empty plan our validator accepts, whether or not the solver finished within the limit."""
    return row.steps > 0 and row.goal_reached and row.failure is None and row.executable_steps == row.steps


def ratios(rows: list[ResultRow], solver: str, baseline: str, late_too: bool) -> dict[str, object]:
    """Per problem, ``solver``'s plan length over ``baseline``'s, and their summary."""
    by_problem: dict[str, dict[str, ResultRow]] = {}
    for row in rows:
        by_problem.setdefault(row.problem_id, {})[row.solver] = row
    per_problem = {}
    for problem, solvers in sorted(by_problem.items()):
        mine, theirs = solvers.get(solver), solvers.get(baseline)
        if mine is None or theirs is None or not mine.valid or mine.steps == 0:
            continue
        counted = returned_a_plan(theirs) if late_too else theirs.valid and theirs.steps > 0
        if counted:
            per_problem[problem] = (mine.steps, theirs.steps, mine.steps / theirs.steps)
    values = [r for _, _, r in per_problem.values()]
    return {
        "solver": solver,
        "baseline": baseline,
        "baseline_plans": "returned, late ones too" if late_too else "valid within the time limit",
        "problems": len(values),
        "median": statistics.median(values) if values else None,
        "mean": statistics.fmean(values) if values else None,
        "max": max(values) if values else None,
        f"within_{WITHIN}x": sum(v <= WITHIN for v in values),
        "per_problem": {
            p: {"steps": a, "baseline_steps": b, "ratio": round(r, 4)} for p, (a, b, r) in per_problem.items()
        },
    }


def markdown(results: list[dict[str, object]], command: str | None) -> str:
    lines = ["# Plan length against the baseline", ""]
    if command:
        lines += [f"Benchmark: `{command}`", ""]
    lines += [
        f"Ratio of each plan's length to the baseline's on the same problem; `<= {WITHIN}x`: problems within the "
        "issue's target. Only problems where both plans are valid and non-empty count.",
        "",
    ]
    cells = [
        [r["solver"], r["baseline_plans"], r["problems"]]
        + ["-" if r[k] is None else f"{r[k]:.3f}" for k in ("median", "mean", "max")]
        + [f"{r[f'within_{WITHIN}x']}/{r['problems']}"]
        for r in results
    ]
    head = ["solver", "baseline plans", "problems", "median", "mean", "max", f"<= {WITHIN}x"]
    return "\n".join(lines) + "\n" + markdown_table(head, cells)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="a gideon-cd bench --out folder")
    parser.add_argument("--baseline", default="fast-downward")
    args = parser.parse_args()
    rows = list(ResultsLog(args.out / "results.jsonl").rows.values())
    solvers = sorted({r.solver for r in rows if r.kind == "model"})
    results = [ratios(rows, s, args.baseline, late) for late in (False, True) for s in solvers]
    run = json.loads((args.out / "run.json").read_text(encoding="utf-8"))
    text = markdown(results, run.get("command"))
    write_results(args.out, {"length_ratio.json": results, "length_ratio.md": text})
    print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
