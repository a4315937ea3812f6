"""Default ``plan(domain, problem)`` against ``plan(..., model=load_lite_model())``: a plan, the first call, same plans.

Usage (what produced bench/results/default_path/)::

    python3 bench/default_path.py --out bench/results/default_path

The problems are fresh PlanBench-style blocksworld problems of 4-5 blocks, drawn by our own
generator (``dpgc/blocksworld.json`` with its block count narrowed to ``--blocks``, seed
``--seed``), written to a temporary folder and planned from their files as a user would. In
one process, after one untimed call each, every problem is planned ``--rounds`` times by the
default ``gideon_cd.plan(domain, problem)`` and by ``plan(domain, problem, model=lite)`` with
``lite = load_lite_model()`` loaded once, each problem by both in turn (the order rotating) so that
load on the machine falls on both alike; the ratio of their seconds over all rounds is the figure
(target: at most 1.2).
``--torch`` adds the loop with ``model=load_model()`` (transformers), what the default ran
before 2026-12-24. Every plan is checked identical (actions and status) to the default's.

The first call is timed in fresh processes (``--fresh`` each): ``python3 -c`` importing
``gideon_cd`` and calling the default ``plan()`` once, from before the import to the plan
(target: under 2 s), its whole process's wall time too, and whether torch got imported.
The environment is passed on as it is (this script sets no thread count).

Writes ``results.json`` and ``table.md`` to ``--out``; its ``notes.md`` says what the figures mean.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import RESULTS, ROOT, command_line, commit, markdown_table, today, write_results

import gideon_cd
from gideon_cd.data.generator import generate_problems
from gideon_cd.lm.loading import runs_on_lite
from gideon_cd.resources import domain_path, dpgc_dir

FIRST_CALL = """
import sys, time
start = time.perf_counter()
import gideon_cd
result = gideon_cd.plan(sys.argv[1], sys.argv[2])
elapsed = time.perf_counter() - start
print(f"{elapsed:.4f} {result.status} {len(result.actions)} {'torch' in sys.modules}")
"""


def blocksworld_problems(folder: Path, count: int, blocks: tuple[int, int], seed: int) -> list[Path]:
    """``count`` fresh blocksworld problems of ``blocks`` blocks from our generator, written into ``folder``."""
    config = json.loads((Path(dpgc_dir()) / "blocksworld.json").read_text())
    config["objects_pools"]["blocks"]["count"] = list(blocks)
    paths = []
    for problem in generate_problems(domain_path("blocksworld"), config, count, seed=seed):
        path = folder / f"{problem.name}.pddl"
        path.write_text(problem.text)
        paths.append(path)
    return paths


def timed_plan(domain: Path, problem: Path, model) -> tuple[float, object]:
    """Seconds (wall) to plan ``problem`` with ``model`` (``None``: the default call), and the result."""
    start = time.perf_counter()
    if model is None:
        result = gideon_cd.plan(domain, problem)
    else:
        result = gideon_cd.plan(domain, problem, model=model)
    return time.perf_counter() - start, result


def first_calls(domain: Path, problem: Path, count: int) -> list[dict]:
    """The default first call in ``count`` fresh processes: seconds from ``import gideon_cd`` to the plan."""
    rows = []
    for _ in range(count):
        start = time.perf_counter()
        done = subprocess.run(
            [sys.executable, "-c", FIRST_CALL, str(domain), str(problem)],
            capture_output=True,
            text=True,
            cwd=ROOT,
            check=True,
        )
        process_s = time.perf_counter() - start
        seconds, status, steps, torch_imported = done.stdout.split()
        rows.append(
            {
                "import_and_plan_s": float(seconds),
                "process_s": round(process_s, 4),
                "status": status,
                "steps": int(steps),
                "torch_imported": torch_imported == "True",
            }
        )
    return rows


def same_plans(a: list, b: list) -> int:
    return sum(x.actions == y.actions and x.status == y.status for x, y in zip(a, b))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", type=int, default=10)
    parser.add_argument("--blocks", default="4,5", help="fewest and most blocks (default 4,5)")
    parser.add_argument("--seed", type=int, default=20261224, help="the generator's seed")
    parser.add_argument("--rounds", type=int, default=3, help="times each loop plans every problem")
    parser.add_argument("--fresh", type=int, default=3, help="fresh processes timing the first call")
    parser.add_argument("--torch", action="store_true", help="also the loop with load_model() (transformers)")
    parser.add_argument("--out", type=Path, default=RESULTS / "default_path")
    args = parser.parse_args()
    if args.problems < 1 or args.rounds < 1 or args.fresh < 1:
        parser.error("--problems, --rounds and --fresh must be at least 1")
    low, high = (int(n) for n in args.blocks.split(","))
    domain = domain_path("blocksworld")
    with tempfile.TemporaryDirectory(prefix="default_path_") as tmp:
        problems = blocksworld_problems(Path(tmp), args.problems, (low, high), args.seed)
        fresh = first_calls(domain, problems[0], args.fresh)
        print(json.dumps({"first_calls": fresh}), flush=True)
        lite = gideon_cd.load_lite_model()
        loops: dict[str, object] = {"default plan()": None, "plan(model=load_lite_model())": lite}
        if args.torch:
            loops["plan(model=load_model())"] = gideon_cd.load_model(device="cpu")
        for model in loops.values():  # untimed: the default call loads (and keeps) its model here
            gideon_cd.plan(domain, problems[0], model=model)
        seconds: dict[str, list[float]] = {name: [0.0] * args.rounds for name in loops}
        results: dict[str, list] = {name: [None] * len(problems) for name in loops}
        names = list(loops)
        for round_number in range(args.rounds):
            for index, problem in enumerate(problems):  # each problem by every runtime in turn, the order rotating
                turn = (round_number + index) % len(names)
                for name in names[turn:] + names[:turn]:
                    wall, results[name][index] = timed_plan(domain, problem, loops[name])
                    seconds[name][round_number] += wall / len(problems)
            print(json.dumps({"round": round_number, **{n: round(seconds[n][round_number], 4) for n in names}}))
    default = results["default plan()"]
    rows = []
    for name in loops:
        per_plan = statistics.median(seconds[name])
        rows.append(
            {
                "run": name,
                "s_per_plan_median": round(per_plan, 4),
                "s_per_plan_rounds": [round(s, 4) for s in seconds[name]],
                "solved": sum(r.solved for r in results[name]),
                "identical_to_default": same_plans(default, results[name]),
            }
        )
    lite_s = sum(seconds[names[1]])
    for row, name in zip(rows, names):
        row["x_lite"] = round(sum(seconds[name]) / lite_s, 3)  # all rounds' seconds against the lite model's
    first = [r["import_and_plan_s"] for r in fresh]
    summary = {
        "date": today(),
        "commit": commit(),
        "command": command_line(),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end",
        "environment_threads": {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")},
        "default_runtime": "lite" if runs_on_lite(None, "state") else "transformers",
        "problems": {"domain": "blocksworld", "blocks": [low, high], "seed": args.seed, "count": len(problems)},
        "rows": rows,
        "first_calls": fresh,
        "first_call_median_s": round(statistics.median(first), 4),
        "targets": {"default_x_lite_at_most": 1.2, "first_call_under_s": 2.0},
    }
    table = markdown_table(
        ["run", "s a plan (median of rounds)", "x explicit lite (all rounds)", "solved", "identical to default"],
        [
            (
                r["run"],
                f"{r['s_per_plan_median']:.3f}",
                f"{r['x_lite']:.2f}",
                f"{r['solved']}/{len(problems)}",
                f"{r['identical_to_default']}/{len(problems)}",
            )
            for r in rows
        ],
        right=(1, 2),
    )
    table += (
        f"\nFirst default call in a fresh process (import gideon_cd + plan): median {statistics.median(first):.2f} s"
        f" of {len(first)} ({', '.join(f'{s:.2f}' for s in first)}); whole process "
        f"{statistics.median(r['process_s'] for r in fresh):.2f} s; torch imported: "
        f"{any(r['torch_imported'] for r in fresh)}.\n\n{len(problems)} blocksworld problems of {low}-{high} blocks "
        f"(seed {args.seed}), state mode, greedy; {summary['date']}, commit {summary['commit']}.\n"
    )
    write_results(args.out, {"results.json": summary, "table.md": table})
    print(table)


if __name__ == "__main__":
    main()
