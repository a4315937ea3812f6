"""A learned model (``gideon-cd learn``) on problems it was not given, beside Fast Downward lama-first.

Usage (what produced bench/results/learn/ferry_heldout.json; see bench/results/learn/notes.md)::

    python3 bench/learn_heldout.py DK DOMAIN PROBLEM... --time-limit 30 --out bench/results/learn/ferry_heldout.json

Each problem is planned with the model in state mode (plan shortened, as ``gideon-cd plan --shorten``
gives it), by the model alone (no fallback search) and in search mode, and solved without a model by
the package's greedy h_FF search (``ff-greedy``, the default's fallback) and by lama-first, each under
the same time limit on one thread. It prints one row a problem and the totals: solved, the
median plan length against lama-first's where both solved, and the IPC satisficing score (the best plan of
the run as reference). A problem ``plan()`` refuses (a grounding past its
limit) is a ``refused`` row. The model rows take ``plan()``'s own step limit unless ``--max-steps`` is given
(until 2026-12-25 the script always passed 5000: give ``--max-steps 5000`` to repeat those runs).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from common import ipc_scores

import gideon_cd
from gideon_cd.data.storage import atomic_write_json
from gideon_cd.planners import get_planner

SOLVERS = (  # (row key, mode, plan() options): the default, the model alone, search mode
    ("default", "state", {}),
    ("model alone", "state", {"fallback": None}),
    ("search", "search", {}),
)
PLANNERS = (  # (row key, planner, options): the model-free search of the default, and the field's baseline
    ("ff-greedy", "builtin", {"weight": None}),
    ("lama-first", "fast-downward", {}),
)
KEYS = tuple(key for key, _, _ in SOLVERS) + tuple(key for key, _, _ in PLANNERS)


def run(
    model: str,
    domain: Path,
    problem: Path,
    time_limit: float,
    keys: tuple[str, ...] = KEYS,
    max_steps: int | None = None,
) -> dict:
    """One problem's row: each solver's (of ``keys``) status, length and seconds (``max_steps``: the model rows'
    step limit, ``None``: ``plan()``'s)."""
    row: dict = {"problem": problem.name}
    steps = {} if max_steps is None else {"max_steps": max_steps}
    for key, mode, options in (solver for solver in SOLVERS if solver[0] in keys):
        started = time.perf_counter()
        try:
            result = gideon_cd.plan(
                str(domain), str(problem), model=model, mode=mode, time_limit=time_limit, **steps, **options
            )
        except gideon_cd.GideonError as err:  # refused before planning (the grounding limit): a row, not a crash
            row[key] = {"status": "refused", "length": None, "s": round(time.perf_counter() - started, 2)}
            row[key]["message"] = str(err)[:300]
            continue
        seconds = time.perf_counter() - started
        solved = result.solved and result.report.valid
        row[key] = {
            "status": str(result.status),
            "length": len(result.actions) if solved else None,
            "s": round(seconds, 2),
            "found_by": str(result.found_by) if result.found_by else None,
        }
    for key, name, options in (planner for planner in PLANNERS if planner[0] in keys):
        found = get_planner(name, **options).solve(domain, problem, time_limit=time_limit)
        length = len(found.plan) if found.solved else None
        row[key] = {"status": found.status, "length": length, "s": round(found.time_s, 2)}
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument("domain", type=Path)
    parser.add_argument("problems", type=Path, nargs="+")
    parser.add_argument("--time-limit", type=float, default=30.0)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--solvers", default=",".join(KEYS), help=f"comma-separated, of: {', '.join(KEYS)}")
    parser.add_argument("--max-steps", type=int, help="the model rows' step limit (default: plan()'s)")
    args = parser.parse_args()
    keys = tuple(key for key in KEYS if key in args.solvers.split(","))
    if "lama-first" not in keys:
        parser.error("--solvers must include lama-first: lengths are given against it")
    for problem in args.problems:  # every file read before the first run: bad input stops it at once, not an hour in
        try:
            gideon_cd.load_task(args.domain, problem)
        except gideon_cd.GideonError as err:
            parser.exit(2, f"learn_heldout.py: {err}\n")
    import torch

    torch.set_num_threads(1)
    rows = []
    print(f"{'problem':10} " + " ".join(f"{key:>16}" for key in keys))
    for problem in args.problems:
        row = run(args.model, args.domain, problem, args.time_limit, keys, args.max_steps)
        rows.append(row)
        cells = [f"{row[k]['status']}:{row[k]['length'] or '-'}" for k in keys]
        print(f"{row['problem']:10} " + " ".join(f"{c:>16}" for c in cells), flush=True)
    totals = {}
    domain = args.domain.parent.name  # one domain and one set: ipc_scores names each score domain/set/solver
    scored = []
    for r in rows:
        for key in keys:
            length = r[key]["length"]
            scored.append({"domain": domain, "set": "all", "problem": r["problem"], "solver": key})
            scored[-1].update(valid=length is not None, length=length)
    scores = ipc_scores(scored)
    for key in keys:
        ratios = [
            r[key]["length"] / r["lama-first"]["length"] for r in rows if r[key]["length"] and r["lama-first"]["length"]
        ]
        totals[key] = {
            "solved": sum(r[key]["length"] is not None for r in rows),
            "median_length_vs_lama": round(statistics.median(ratios), 3) if ratios else None,
            "ipc_score": scores.get(f"{domain}/all/{key}", 0.0),
        }
        print(
            f"{key}: {totals[key]['solved']}/{len(rows)} solved, "
            f"median length {totals[key]['median_length_vs_lama']}x lama-first, IPC score {totals[key]['ipc_score']}"
        )
    if args.out:
        found = {"model": args.model, "time_limit": args.time_limit, "max_steps": args.max_steps}
        atomic_write_json(args.out, {**found, "rows": rows, "totals": totals})


if __name__ == "__main__":
    main()
