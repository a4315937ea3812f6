"""Issue #38's medium table: per IPC domain, problems solved and IPC score at the chosen sizes, default against
h_FF greedy and lama-first, from ``bench/learn_heldout.py``'s results and a ``bench/scale.py`` grid's rows.

    python3 bench/ipc_medium_table.py bench/results/search_chain/medium bench/results/search_chain/scale/rows.jsonl

The six IPC domains without a DPGC config come from ``MEDIUM/results_<domain>.json`` (problems named
``<size>x_<n>.pddl``, as ``bench/ipc_problems.py`` writes them); the four bundled ones from the grid's rows
(Fast Downward's rows are lama-first's). The IPC score's reference is the best plan of the three solvers
(:func:`common.ipc_scores`).
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

from common import ipc_scores, markdown_table

SOLVERS = ("default", "ff-greedy", "lama-first")
BUNDLED = ("blocksworld", "ferry", "miconic", "spanner")  # the IPC domains the scale grid draws from DPGC configs
GRID_NAMES = {"fast-downward": "lama-first"}  # the grid's solver names, as the table gives them


def heldout_rows(path: Path, domain: str, sizes: set[str]) -> list[dict]:
    """``path``'s runs (a ``learn_heldout.py`` result) at ``sizes``, as :func:`common.ipc_scores` reads them."""
    rows = []
    for row in json.loads(path.read_text())["rows"]:
        size = row["problem"].split("_")[0]
        for solver in SOLVERS:
            if size in sizes and solver in row:
                run = row[solver]
                solved = run["status"] == "solved" and run["length"] is not None
                rows.append({"domain": domain, "set": size, "problem": row["problem"], "solver": solver})
                rows[-1].update(valid=solved, length=run["length"])
    return rows


def grid_rows(path: Path, sizes: set[str]) -> list[dict]:
    """The scale grid's runs of the bundled IPC domains at ``sizes`` (``rows.jsonl``)."""
    rows = []
    for line in path.read_text().splitlines():
        row = json.loads(line)
        solver = GRID_NAMES.get(row["solver"], row["solver"])
        if row["domain"] in BUNDLED and row["set"] in sizes and solver in SOLVERS:
            rows.append({"domain": row["domain"], "set": row["set"], "problem": row["key"], "solver": solver})
            rows[-1].update(valid=bool(row["valid"]), length=row["length"])
    return rows


def against(mine: float, theirs: float) -> str:
    return "ahead" if mine > theirs else "behind" if mine < theirs else "level"


def table(rows: list[dict]) -> str:
    """Per domain and solver, solved (IPC score) summed over the sizes; then the default against lama-first."""
    scores = ipc_scores(rows)
    solved: dict[tuple[str, str], int] = defaultdict(int)
    score: dict[tuple[str, str], float] = defaultdict(float)
    for r in rows:
        solved[r["domain"], r["solver"]] += r["valid"]
    for name, value in scores.items():
        domain, _, solver = name.split("/")
        score[domain, solver] += value
    domains = sorted({r["domain"] for r in rows})
    cells, ahead = [], defaultdict(int)
    for domain in domains:
        runs = [f"{solved[domain, s]} ({score[domain, s]:.2f})" for s in SOLVERS]
        coverage = against(solved[domain, "default"], solved[domain, "lama-first"])
        quality = against(round(score[domain, "default"], 2), round(score[domain, "lama-first"], 2))
        ahead["coverage", coverage] += 1
        ahead["score", quality] += 1
        cells.append([domain, *runs, coverage, quality])
    totals = [f"{sum(solved[d, s] for d in domains)} ({sum(score[d, s] for d in domains):.2f})" for s in SOLVERS]
    summary = [f"ahead on {ahead[k, 'ahead']}, behind on {ahead[k, 'behind']}" for k in ("coverage", "score")]
    cells.append(["**all**", *totals, *summary])
    header = ["domain", *SOLVERS, "coverage against lama-first", "IPC score against lama-first"]
    return markdown_table(header, cells, right=(1, 2, 3))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("medium", type=Path, help="folder of learn_heldout.py's results_<domain>.json")
    p.add_argument("grid", type=Path, help="a scale.py grid's rows.jsonl, for the bundled IPC domains")
    p.add_argument("--sizes", nargs="+", default=["2x", "5x"], help="the sizes to count (default 2x 5x)")
    args = p.parse_args(argv)
    sizes = set(args.sizes)
    rows = grid_rows(args.grid, sizes)
    for path in sorted(args.medium.glob("results_*.json")):
        rows += heldout_rows(path, path.stem.removeprefix("results_"), sizes)
    print(table(rows), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
