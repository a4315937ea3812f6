"""The learning protocol at 1x, 2x and 5x (issue #38): learn a domain from its smallest problems, plan larger ones.

Usage (what produced bench/results/learn/scale/; its ``notes.md`` has the figures)::

    python3 bench/learn_scale.py --domains childsnack ferry --budget 5 --problems 2 --time-limit 60 --workers 2

Problems: a domain's folder in ``--ipc`` (default ``../shared/ipc23``) holds ``domain.pddl`` and the
``training/`` problems the IPC 2023 learning track hands to learners (no plans). They are sorted by
object count (domain constants left out; then by name); the ``--examples`` smallest are the ones
``learn`` is given, and the unit size ``u`` is the largest object count among them. For each factor
in ``--sizes``, the test set is the ``--problems`` problems *not* given to ``learn`` whose object
count is nearest ``factor x u`` (a problem goes to one factor only, the smaller first); each row
keeps its real ratio, since the training problems stop at 2.4-7.5x the smallest ones (rovers and
sokoban reach about 3x, so their ``5x`` is their largest). The track's test problems are never read.
Why training problems and not drawn ones: the six domains we do not bundle have no generator of
ours, and problems the track made at larger sizes test generalisation in size as the track does.

Learning: ``gideon-cd learn DOMAIN EXAMPLES --out RUNS/<domain> --budget B`` in its own process on
one core, as a user runs it (its defaults otherwise); its wall time is the row's learning time. A
rerun finds a finished model folder (its card written) and does not learn again; an interrupted
``learn`` continues where it stopped (``learn``'s own resume).

Solvers, each run by ``scale.py``'s runner (a process pinned to one core, same time limit,
process start and model load not counted): ``default`` (``plan(domain, problem, model=DK)``),
``search`` (the same, ``mode="search"``), the model-free ``ff-greedy`` and ``random-helpful``, and
Fast Downward ``lama-first``. Reported per domain, size and solver: coverage, median plan length
against Fast Downward's, the IPC satisficing score (over the problems, the best plan length any
solver of the run found over this solver's, 0 unsolved: the track's score with this run's best as
reference) and the learning time. Writes ``rows.jsonl`` (a rerun skips the runs there),
``learning.json``, ``summary.json`` and ``summary.md`` under ``--out``, and prints the table.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import scale
from common import RESULTS, ROOT, command_line, ipc_scores, markdown_table, write_results

IPC = ROOT.parent / "shared" / "ipc23"
DOMAINS = ("blocksworld", "childsnack", "ferry", "floortile", "miconic", "rovers", "satellite", "sokoban", "spanner")
DOMAINS += ("transport",)
SIZES = (1.0, 2.0, 5.0)
SOLVERS = ("default", "search", "ff-greedy", "random-helpful", "fast-downward")
CARD = "README.md"  # a learn folder's model card, written as its last stage ends


def object_count(domain_text: str, problem: Path) -> int:
    """The objects ``problem`` declares (domain constants not counted)."""
    from gideon_cd.pddl.task import parse_task

    task = parse_task(domain_text, problem.read_text(encoding="utf-8"), problem_file=str(problem))
    return sum(1 for name in task.objects if name not in task.domain_constants)


def split(folder: Path, examples: int, sizes: list[float], per_size: int) -> dict:
    """The examples ``learn`` gets and each factor's test problems (see the module docstring)."""
    domain_text = (folder / "domain.pddl").read_text(encoding="utf-8")
    counted = sorted((object_count(domain_text, p), p.name, p) for p in (folder / "training").glob("*.pddl"))
    given = counted[:examples]
    unit = max(n for n, _, _ in given)
    left = counted[examples:]
    tests = {}
    for factor in sorted(sizes):
        nearest = sorted(left, key=lambda item, f=factor: (abs(item[0] - f * unit), item[1]))[:per_size]
        left = [item for item in left if item not in nearest]
        tests[factor] = [{"problem": p, "objects": n, "ratio": round(n / unit, 2)} for n, _, p in nearest]
    return {"unit": unit, "examples": [p for _, _, p in given], "tests": tests}


def learn_one(domain: str, folder: Path, examples: list[Path], out: Path, budget: float, cpu: int) -> dict:
    """``gideon-cd learn`` on ``examples`` into ``out``, pinned to ``cpu`` (skipped where ``out`` has its card); what it
    took, with the command as the record shows it (the examples' paths left out)."""
    if (out / CARD).is_file():
        return {"domain": domain, "skipped": True}
    options = ["--out", str(out), "--budget", f"{budget:g}"]
    command = ["gideon-cd", "learn", str(folder / "domain.pddl"), *map(str, examples), *options]
    shown = " ".join(["gideon-cd", "learn", str(folder / "domain.pddl"), "<examples>", *options])
    out.parent.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    with (out.parent / f"{domain}.log").open("a") as log:
        rc = subprocess.run(
            command, stdout=log, stderr=subprocess.STDOUT, preexec_fn=lambda: os.sched_setaffinity(0, {cpu})
        ).returncode
    return {"domain": domain, "rc": rc, "seconds": round(time.perf_counter() - started, 1), "command": shown}


def learn_all(plans: dict, args: argparse.Namespace) -> dict:
    """Every domain learned, ``--workers`` at a time, each on a core of its own; per domain what it took."""
    from concurrent.futures import ThreadPoolExecutor

    record_path = args.out / "learning.json"
    record = json.loads(record_path.read_text()) if record_path.is_file() else {}
    free = sorted(os.sched_getaffinity(0))[: args.workers]

    def one(domain: str) -> None:
        cpu = free.pop(0)
        try:
            print(f"  learning {domain} on core {cpu}", file=sys.stderr, flush=True)
            done = learn_one(domain, args.ipc / domain, plans[domain]["examples"], args.runs / domain, args.budget, cpu)
        finally:
            free.append(cpu)
        if not done.get("skipped"):
            record[domain] = {**done, "budget_minutes": args.budget}
            write_results(args.out, {"learning.json": record})
        print(f"  learned {domain}: {record.get(domain)}", file=sys.stderr, flush=True)

    with ThreadPoolExecutor(args.workers) as pool:
        list(pool.map(one, plans))
    return record


def collect_jobs(plans: dict, args: argparse.Namespace) -> list[dict]:
    """Every (test problem, solver) run, with the domain's file and its learned model."""
    jobs = []
    for domain, plan in plans.items():
        for factor, tests in plan["tests"].items():
            for test in tests:
                for solver in args.solvers:
                    job = {"domain": domain, "set": scale.size_name(factor), "factor": factor, "seed": 0}
                    job.update(problem=test["problem"].name, key=f"{domain}/{test['problem'].name}", solver=solver)
                    job.update(time_limit=args.time_limit, max_steps=args.max_steps, ratio=test["ratio"])
                    job.update(problem_text=test["problem"].read_text(encoding="utf-8"))
                    job.update(domain_file=str(args.ipc / domain / "domain.pddl"), model=str(args.runs / domain))
                    jobs.append(job)
    return jobs


def markdown(table: dict, plans: dict, learning: dict, command: str, time_limit: float) -> str:
    """summary.md: the command, what the columns mean, then a row per domain, size and solver."""
    head = ["domain", "size", "objects / u", "solver", "coverage", "IPC score", "length / FD", "plan s", "learn min"]
    cells = []
    for t in table.values():
        tests = plans[t["domain"]]["tests"][t["factor"]]
        ratios = "-".join(sorted({f"{x['ratio']:g}" for x in tests}, key=float))
        minutes = learning.get(t["domain"], {}).get("seconds")
        cells.append([t["domain"], t["set"], ratios, t["solver"], f"{t['valid']}/{t['n']}", f"{t['ipc_score']:.2f}"])
        cells[-1] += ["" if t["median_length_vs_fd"] is None else f"{t['median_length_vs_fd']:.2f}"]
        cells[-1] += ["" if t["median_plan_s"] is None else f"{t['median_plan_s']:.2f}"]
        cells[-1] += ["" if minutes is None else f"{minutes / 60:.1f}"]
    units = "; ".join(f"{d} u={p['unit']} ({len(p['examples'])} examples)" for d, p in plans.items())
    notes = (
        f"Each run on one core, {time_limit:g} s a problem; process start, imports and the model's load not counted."
        " objects / u: the test problems' object counts over the largest example's. IPC score: over the problems,"
        " the shortest plan any solver of this run found over this solver's (0 unsolved). length / FD: median of"
        " per-problem ratios where both solved. learn min: wall minutes of `gideon-cd learn` on its own core.\n\n"
        f"Units: {units}.\n\n"
    )
    return f"`{command}`\n\n" + notes + markdown_table(head, cells, right=range(4, 9))


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--domains", nargs="+", default=list(DOMAINS))
    p.add_argument("--ipc", type=Path, default=IPC, help="a folder of <domain>/domain.pddl and <domain>/training/")
    p.add_argument("--examples", type=int, default=10, help="the smallest problems given to learn")
    p.add_argument("--sizes", nargs="+", type=float, default=list(SIZES), help="multiples of the largest example")
    p.add_argument("--problems", type=int, default=2, help="test problems per domain and size")
    p.add_argument("--budget", type=float, default=60.0, help="learn's --budget, minutes")
    p.add_argument("--time-limit", type=float, default=60.0, help="seconds per problem, every solver")
    p.add_argument("--solvers", nargs="+", default=list(SOLVERS), choices=SOLVERS)
    p.add_argument("--max-steps", type=int, help="the step limit of the model rows and the walks (default: plan()'s)")
    p.add_argument("--workers", type=int, default=1, help="runs at a time, each pinned to a core of its own")
    p.add_argument("--runs", type=Path, default=ROOT / "runs" / "learn_scale", help="where the model folders go")
    p.add_argument("--out", type=Path, default=RESULTS / "learn" / "scale")
    args = p.parse_args(argv)
    missing = [d for d in args.domains if not (args.ipc / d / "domain.pddl").is_file()]
    cores = len(os.sched_getaffinity(0))
    if missing or args.examples < 1 or args.problems < 1 or not 1 <= args.workers <= cores:
        p.error(f"no domain.pddl for {missing} in {args.ipc}" if missing else f"--workers 1 to {cores}, counts >= 1")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    plans = {d: split(args.ipc / d, args.examples, args.sizes, args.problems) for d in args.domains}
    learning = learn_all(plans, args)
    log_path = args.out / "rows.jsonl"
    rows = [json.loads(line) for line in log_path.read_text().splitlines()] if log_path.exists() else []
    jobs = collect_jobs(plans, args)
    done = {scale.run_key(r) for r in rows}
    todo = [j for j in jobs if scale.run_key(j) not in done]
    print(f"{len(todo)} runs to make ({len(jobs) - len(todo)} of {len(jobs)} already in {log_path})", file=sys.stderr)
    rows += scale.run_grid(todo, log_path, args.workers)
    wanted = {scale.run_key(j): j for j in jobs}
    grid = [{**scale.judged(r), "ratio": wanted[scale.run_key(r)]["ratio"]} for r in rows if scale.run_key(r) in wanted]
    table = scale.scale_summary(grid)
    for name, score in ipc_scores(grid).items():
        table[name]["ipc_score"] = score
    command = command_line(argv)
    text = markdown(table, plans, learning, command, args.time_limit)
    splits = {
        d: {"unit": p["unit"], "examples": [e.name for e in p["examples"]]}
        | {
            "tests": {
                scale.size_name(f): [{**t, "problem": t["problem"].name} for t in ts] for f, ts in p["tests"].items()
            }
        }
        for d, p in plans.items()
    }
    summary = {"command": command, "time_limit_s": args.time_limit, "budget_minutes": args.budget, "splits": splits}
    summary.update(learning=learning, results=table)
    write_results(args.out, {"summary.json": summary, "summary.md": text})
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
