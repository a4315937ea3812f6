"""Scaling benchmark (issue #37): each growable bundled domain at 1x-20x its largest training size, every solver.

Usage (the smoke slice in bench/results/scale/ was made by the command its ``summary.md`` names)::

    python3 bench/scale.py --domains blocksworld ferry --sizes 1 2 5 --problems 2 --time-limit 20

Problems: for each domain in ``--domains`` and each factor in ``--sizes``, ``--problems`` problems
drawn from the domain's bundled DPGC config with every ranged pool fixed at that multiple of its
largest count (:func:`common.drawn_problems`, so 1x is the largest training size), at a seed of our
own per size (``--seed`` plus the factor: never a published instance set). With ``--dataset``, a
problem the model's training data holds is left out (:func:`common.seen_keys`).

Solvers (``--solvers``), each on every problem under the same ``--time-limit``:

- ``default``: ``plan(domain_file, problem_file, time_limit=T)``, as a user calls it (state mode
  and every other default of :class:`gideon_cd.PlanOptions`); the row keeps the mode the result
  names and, where the result says which part found the plan, that too (``found_by``);
- ``search``: the same call with ``mode="search"``;
- ``random``, ``random-helpful``: the no-model walks of ``bench/eval_domains.py`` (state mode's
  masking and loop avoidance with a random choice, unpruned and pruned to FF's helpful actions),
  with plan()'s step limit;
- ``ff-greedy``: the package's h_FF search without the model (``builtin`` planner, pure greedy:
  lazy evaluation and a preferred queue of helpful actions);
- ``fast-downward``: Fast Downward lama-first through the package's planner interface.

Fairness: each run is its own process pinned to one core (``os.sched_setaffinity``; ``--workers``
processes at a time, each on a core of its own; Fast Downward's processes inherit the pin) with one
BLAS thread. Python's start, the package's import and the model's load (about 0.2 s on the lite
runtime) are NOT counted, for any solver; every solver's clock starts at the same call with the
same two file paths, so reading and grounding the PDDL is counted for everyone. A run that
overstays its limit by ``GRACE_S`` is killed and counts as unsolved (``killed``). The limit is wall-clock
time for everyone: a plan that came later than ``--time-limit`` plus ``LATE_S`` counts as unsolved
(``over-time``; ``rows.jsonl`` keeps the solver's own outcome), since Fast Downward's own limit is CPU
time and so lets it overstay on a loaded machine. Each row keeps the CPU seconds of its call too
(``cpu_s``, child processes included, except those a killed Fast Downward never reaped).

Per domain, size and solver it reports coverage; the median, over the problems both it and Fast
Downward solved, of its plan length as returned over Fast Downward's, and of the length as written
(the model's before shortening: ``result.shortened_from``; the walks' as walked; ``ff-greedy``'s
before action elimination); medians over solved problems of the time to the first action (the
streamed first step in state mode; the whole plan for the others, which return plans whole) and of
the time to the plan; and milliseconds per step over every run (time to plan over the steps taken:
actions written for state mode and the walks, nodes expanded for the searches). Writes to ``--out``
``rows.jsonl`` (a line per finished run; a rerun skips the runs already there), ``summary.json``,
``summary.md`` and ``coverage.png`` (coverage against size, a panel per domain); the table is
printed too. Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import eval_domains
from common import RESULTS, command_line, cpu_seconds, drawn_problems, markdown_table, seen_keys, write_results
from eval_domains import NO_MODEL, summarise

DOMAINS = tuple(d for d in eval_domains.DOMAINS if d not in eval_domains.FIXED_SIZES)  # those whose size can grow
SIZES = (1.0, 2.0, 5.0, 10.0, 20.0)
MODEL_SOLVERS = {"default": "state", "search": "search"}  # solver -> plan()'s mode (default: as plan() is called)
PLANNER_SOLVERS = {"random": "random", "random-helpful": "random-helpful", "ff-greedy": "builtin"}
PLANNER_SOLVERS["fast-downward"] = "fast-downward"  # lama-first, the planner's default alias
SOLVERS = (*MODEL_SOLVERS, *PLANNER_SOLVERS)
GRACE_S = 60.0  # beyond --time-limit before a run's process is killed: start-up, imports, model load
LATE_S = 1.0  # beyond --time-limit a plan may come and still count: a solver's latency in stopping
_RESULT_FIELDS = {  # PlanResult.to_dict()'s keys as of 2026-12-24; any other key a result gains is kept in the row
    "status",
    "mode",
    "from_state",
    "plan",
    "actions",
    "steps",
    "valid",
    "report",
    "tokens_generated",
    "time_to_first_action_s",
    "total_time_s",
    "action_times_s",
    "search",
    "shortened_from",
}


def size_name(factor: float) -> str:
    """The set a factor names in the rows: ``2x``, ``1.5x``."""
    return f"{factor:g}x"


def run_key(row: dict) -> tuple:
    """What identifies one run: a rerun skips a job whose key a row already has."""
    return (row["domain"], row["set"], row["key"], row["solver"], row["time_limit"], row.get("max_steps"))


def collect_jobs(args: argparse.Namespace) -> list[dict]:
    """Every (problem, solver) run of the grid, problems drawn from the bundled configs at our own seeds."""
    seen = seen_keys(args.dataset) if args.dataset else set()
    jobs = []
    for domain in args.domains:
        for factor in args.sizes:
            seed = args.seed + round(factor * 1000)
            try:
                problems = drawn_problems(domain, factor, args.problems, seed)
            except Exception as err:  # the generator's own limits (2026-12-24: 170+ blocks overflow a float)
                args.undrawn[f"{domain}/{size_name(factor)}"] = f"{type(err).__name__}: {err}"
                print(
                    f"  {domain} {size_name(factor)}: no problems drawn ({type(err).__name__}: {err})", file=sys.stderr
                )
                continue
            for problem in problems:
                if problem.key in seen:
                    print(f"  {domain} {size_name(factor)}: {problem.name} left out (in training)", file=sys.stderr)
                    continue
                for solver in args.solvers:
                    job = {"domain": domain, "set": size_name(factor), "factor": factor, "seed": seed}
                    job.update(problem=problem.name, key=problem.key, solver=solver, time_limit=args.time_limit)
                    job.update(max_steps=args.max_steps, problem_text=problem.text)
                    jobs.append(job)
    return jobs


def object_counts(domains: list[str], sizes: list[float]) -> dict:
    """Per domain and size, each ranged pool's object count (what ``1x``, ``2x`` ... mean in objects)."""
    from gideon_cd.data.dpgc import scaled_sizes
    from gideon_cd.resources import dpgc_dir

    counts = {}
    for domain in domains:
        config = json.loads((dpgc_dir() / f"{domain}.json").read_text())
        ranged = [name for name, pool in config["objects_pools"].items() if isinstance(pool.get("count"), list)]
        scaled = {size_name(f): scaled_sizes(config, f)["objects_pools"] for f in sizes}
        counts[domain] = {size: {name: pools[name]["count"] for name in ranged} for size, pools in scaled.items()}
    return counts


def solve_model(job: dict, domain: Path, problem: Path) -> dict:
    """``plan()`` on the two files as a user calls it, the model loaded beforehand (not counted)."""
    from gideon_cd import GideonError, PlanOptions, plan
    from gideon_cd.lm.loading import planning_model

    mode = MODEL_SOLVERS[job["solver"]]
    overrides = {"time_limit": job["time_limit"]}  # PlanOptions fields only: another keyword would go to generate
    if job["max_steps"] is not None:
        overrides["max_steps"] = job["max_steps"]
    model = job.get("model")  # a model folder (bench/learn_scale.py's learned ones); None: the bundled model
    loading = time.perf_counter()
    planning_model(model, mode, PlanOptions().merged(overrides, shorten=True))  # cached: plan() finds it loaded
    load_s = time.perf_counter() - loading
    mode_argument = {} if job["solver"] == "default" else {"mode": mode}  # the default row: plan() as a user calls it
    model_argument = {} if model is None else {"model": model}
    cpu, started = cpu_seconds(), time.perf_counter()
    try:
        result = plan(domain, problem, **mode_argument, **model_argument, **overrides)
    except GideonError as err:  # refused (a grounding over its limit, a domain not known): a row, not a crash
        seconds = time.perf_counter() - started
        refused = {"valid": False, "status": "refused", "length": 0, "steps": None, "message": str(err)[:300]}
        return {**refused, "seconds": seconds, "cpu_s": cpu_seconds() - cpu}
    seconds, cpu = time.perf_counter() - started, cpu_seconds() - cpu
    written = result.shortened_from or len(result.actions)
    nodes = result.search.nodes_expanded if result.search else None
    data = result.to_dict()
    row = {"valid": bool(result.report.valid), "status": str(result.status), "length": len(result.actions)}
    row.update(written=written, nodes=nodes, steps=nodes if nodes is not None else written)
    row.update(first_action_s=result.time_to_first_action_s, seconds=seconds, cpu_s=cpu, load_s=load_s)
    row["mode"] = str(result.mode)
    row["found_by"] = {k: v for k, v in data.items() if k not in _RESULT_FIELDS} or None
    return row


def solve_planner(job: dict, domain: Path, problem: Path) -> dict:
    """A model-free planner from the package's registry on the two files, under the same limit."""
    from gideon_cd import PlanOptions
    from gideon_cd.planners import get_planner

    name = PLANNER_SOLVERS[job["solver"]]
    if job["solver"] in NO_MODEL:
        planner = get_planner(name, max_steps=job["max_steps"] or PlanOptions().max_steps)
    elif name == "builtin":
        planner = get_planner(name, weight=None)  # pure greedy best-first on h_FF
    else:
        planner = get_planner(name)
    cpu, started = cpu_seconds(), time.perf_counter()
    result = planner.solve(domain, problem, time_limit=job["time_limit"])
    seconds, cpu = time.perf_counter() - started, cpu_seconds() - cpu  # Fast Downward's processes included
    length = len(result.plan or [])
    written = result.stats.get("written", result.stats.get("found_length", length))
    if job["solver"] in NO_MODEL and result.status == "step-limit":
        written = planner.max_steps  # a walk that ran out of steps wrote that many
    nodes = result.stats.get("expanded")
    row = {"valid": result.solved, "status": result.status, "length": length, "written": written, "nodes": nodes}
    row.update(steps=nodes if nodes is not None else (written or None), seconds=seconds, cpu_s=cpu, load_s=0.0)
    row.update(first_action_s=seconds if result.solved else None, message=result.message[:300] or None)
    return row


def run_job_here(job: dict) -> dict:
    """One run in this process (the child): the problem written to a file, then the solver's call on it and the
    job's domain file (``domain_file``; else the bundled domain of that name)."""
    from gideon_cd.resources import domain_path

    domain = Path(job["domain_file"]) if job.get("domain_file") else domain_path(job["domain"])
    with tempfile.TemporaryDirectory(prefix="gideon-scale-") as folder:
        problem = Path(folder) / "problem.pddl"
        problem.write_text(job["problem_text"])
        solve = solve_model if job["solver"] in MODEL_SOLVERS else solve_planner
        return solve(job, domain, problem)


def child_main(cpu: int) -> int:
    """``--run-job CPU``: pin this process to ``cpu``, read a job from stdin, print its outcome as one JSON line."""
    os.sched_setaffinity(0, {cpu})
    job = json.loads(sys.stdin.read())
    print(json.dumps(run_job_here(job)), flush=True)
    return 0


def run_in_child(job: dict, cpu: int) -> dict:
    """One run in a fresh process pinned to ``cpu``, killed with its children ``GRACE_S`` past the limit."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    command = [sys.executable, str(Path(__file__).resolve()), "--run-job", str(cpu)]
    started = time.perf_counter()
    pipes = {"stdin": subprocess.PIPE, "stdout": subprocess.PIPE, "stderr": subprocess.PIPE}
    proc = subprocess.Popen(command, **pipes, text=True, env=env, start_new_session=True)
    row = {k: job[k] for k in ("domain", "set", "factor", "seed", "problem", "key", "solver", "time_limit")}
    row["max_steps"] = job["max_steps"]  # None: plan()'s default
    row["cpu"] = cpu
    try:
        out, err = proc.communicate(json.dumps(job), timeout=job["time_limit"] + GRACE_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)
        proc.communicate()
        row.update(valid=False, status="killed", length=0, seconds=time.perf_counter() - started, steps=None)
        return row
    lines = out.strip().splitlines()
    if proc.returncode != 0 or not lines:
        tail = err.strip().splitlines()[-1:] or [f"exit code {proc.returncode}"]
        row.update(valid=False, status="crash", length=0, seconds=time.perf_counter() - started, steps=None)
        row["message"] = tail[0][:300]
        return row
    row.update(json.loads(lines[-1]))
    row["seconds"] = round(row["seconds"], 3)
    return row


def run_grid(jobs: list[dict], log_path: Path, workers: int) -> list[dict]:
    """Run ``jobs`` ``workers`` at a time, each on a core of its own; every row appended to ``log_path``."""
    free = sorted(os.sched_getaffinity(0))[:workers]  # parse_args allows no more workers than cores
    lock, rows, started = threading.Lock(), [], time.perf_counter()

    def one(job: dict) -> dict:
        with lock:
            cpu = free.pop(0)
        try:
            row = run_in_child(job, cpu)
        finally:
            with lock:
                free.append(cpu)
        row["load_average"] = os.getloadavg()[0]  # the machine's 1-minute load as the run ended: how shared it was
        with lock, log_path.open("a") as log:
            log.write(json.dumps(row) + "\n")
            rows.append(row)
            print(
                f"  [{len(rows)}/{len(jobs)}, {time.perf_counter() - started:.0f} s] {row['domain']} {row['set']} "
                f"{row['problem']} {row['solver']}: {row['status']}, {row['length']} actions, {row['seconds']:.1f} s",
                file=sys.stderr,
                flush=True,
            )
        return row

    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(one, jobs))
    return rows


def _median(values: list) -> float | None:
    present = [v for v in values if v is not None]
    return round(statistics.median(present), 4) if present else None


def judged(row: dict) -> dict:
    """The row as the summary counts it: a plan later than the time limit (plus ``LATE_S``) is not solved."""
    if row["valid"] and row["seconds"] > row["time_limit"] + LATE_S:
        return {**row, "valid": False, "status": "over-time", "solver_status": row["status"]}
    return row


def scale_summary(rows: list[dict]) -> dict:
    """eval_domains' summary per (domain, size, solver) and this benchmark's times: first action, plan, ms a step."""
    table = summarise(rows)
    groups = defaultdict(list)
    for r in rows:
        groups[f"{r['domain']}/{r['set']}/{r['solver']}"].append(r)
    for name, group in groups.items():
        solved = [r for r in group if r["valid"]]
        per_step = [1000 * r["seconds"] / r["steps"] for r in group if r.get("steps")]
        table[name].update(
            factor=group[0]["factor"],
            coverage=table[name]["validity"],
            median_length=_median([r["length"] for r in solved]),
            median_written=_median([r.get("written") for r in solved]),
            median_first_action_s=_median([r.get("first_action_s") for r in solved]),
            median_plan_s=_median([r["seconds"] for r in solved]),
            median_ms_per_step=_median(per_step),
            found_by=sorted({json.dumps(r["found_by"]) for r in solved if r.get("found_by")}) or None,
            median_model_share=_median([share for r in solved if (share := model_share(r)) is not None]),
        )
    order = {solver: i for i, solver in enumerate(SOLVERS)}
    ordered = sorted(table.values(), key=lambda t: (t["domain"], t["factor"], order.get(t["solver"], 99)))
    return {f"{t['domain']}/{t['set']}/{t['solver']}": t for t in ordered}


def model_share(row: dict) -> float | None:
    """The part of a default row's plan as written that the model's walk wrote (the rest the search added);
    ``None`` for solvers that do not say which part found the plan."""
    found = row.get("found_by") or {}
    if "found_by" not in found or not row.get("written"):
        return None
    return (row["written"] - (found.get("search_steps") or 0)) / row["written"]


def load_range(loads: list[float]) -> dict | None:
    """The lowest, median and highest 1-minute load average the runs ended at."""
    if not loads:
        return None
    return {"min": round(min(loads), 2), "median": round(statistics.median(loads), 2), "max": round(max(loads), 2)}


def markdown(table: dict, command: str, time_limit: float, counts: dict, load: dict | None) -> str:
    """summary.md: the command, what the columns mean, then a row per domain, size and solver."""
    head = ["domain", "size", "solver", "n", "coverage", "length / FD", "written / FD", "model wrote"]
    head += ["first action s", "plan s", "ms / step", "statuses"]

    def cell(value: float | None, fmt: str) -> str:
        return "" if value is None else format(value, fmt)

    cells = []
    for t in table.values():
        statuses = ", ".join(f"{k} {v}" for k, v in sorted(t["statuses"].items()))
        cells.append([t["domain"], t["set"], t["solver"], t["n"], f"{t['valid']}/{t['n']}"])
        cells[-1] += [cell(t["median_length_vs_fd"], ".2f"), cell(t["median_written_vs_fd"], ".2f")]
        cells[-1] += [cell(t.get("median_model_share"), ".0%"), cell(t["median_first_action_s"], ".2f")]
        cells[-1] += [cell(t["median_plan_s"], ".2f")]
        cells[-1] += [cell(t["median_ms_per_step"], ".1f"), statuses]
    notes = (
        f"Each run on one core, {time_limit:g} s a problem; process start, imports and the model's load are not"
        " counted for any solver. length / FD and written / FD: medians of per-problem ratios over the problems"
        " both the solver and Fast Downward solved (written: before shortening). model wrote: median share of the"
        " plan as written that the model's walk wrote, the search the rest. first action s, plan s: medians"
        " over solved problems. ms / step: median over every run of time over steps (actions written for state"
        " mode and the walks, nodes expanded for the searches).\n\n"
    )
    sizes = "; ".join(
        f"{domain} "
        + ", ".join(f"{size} " + " ".join(f"{c} {n}" for n, c in pools.items()) for size, pools in by.items())
        for domain, by in counts.items()
    )
    notes += f"Objects per size (ranged pools): {sizes}.\n\n"
    if load is not None:
        notes += (
            f"Machine load (1-minute average as runs ended): {load['min']}-{load['max']}, median {load['median']}.\n\n"
        )
    return f"`{command}`\n\n" + notes + markdown_table(head, cells, right=range(3, 11))


def plot_coverage(table: dict, path: Path) -> None:
    """coverage.png: coverage against size factor, a panel per domain, a line per solver."""
    import matplotlib

    matplotlib.use("Agg")  # set here only: no display, and nothing in the package touches matplotlib's backend
    import matplotlib.pyplot as plt

    domains = sorted({t["domain"] for t in table.values()})
    if not domains:  # nothing ran (no problems drawn): no plot
        return
    fig, axes = plt.subplots(1, len(domains), figsize=(4.5 * len(domains), 3.6), squeeze=False, sharey=True)
    factors = sorted({t["factor"] for t in table.values()})
    for ax, domain in zip(axes[0], domains, strict=True):
        for i, solver in enumerate(SOLVERS):
            shift = 0.012 * (i - len(SOLVERS) / 2)  # equal coverages stay visible side by side
            cells = sorted(
                (t["factor"], t["coverage"]) for t in table.values() if t["domain"] == domain and t["solver"] == solver
            )
            if cells:
                xs, ys = zip(*cells, strict=True)
                ax.plot(xs, [y + shift for y in ys], marker="os^vDx"[i % 6], color=f"C{i}", label=solver)
        ax.set_xscale("log")
        ax.set_xticks(factors, [f"{f:g}x" for f in factors])
        ax.minorticks_off()
        ax.set_title(domain)
        ax.set_xlabel("size (x largest training size)")
        ax.set_ylim(-0.06, 1.06)
    axes[0][0].set_ylabel("coverage")
    axes[0][-1].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--domains", nargs="+", default=list(DOMAINS), choices=DOMAINS)
    p.add_argument("--sizes", nargs="+", type=float, default=list(SIZES), help="multiples of the largest training size")
    p.add_argument("--problems", type=int, default=10, help="problems per domain and size")
    p.add_argument("--time-limit", type=float, default=60.0, help="seconds per problem, every solver")
    p.add_argument("--solvers", nargs="+", default=list(SOLVERS), choices=SOLVERS)
    p.add_argument("--max-steps", type=int, help="the step limit of the model rows and the walks (default: plan()'s)")
    p.add_argument("--seed", type=int, default=37_000, help="base seed; each size draws at this plus 1000 x factor")
    p.add_argument("--dataset", type=Path, help="a model's pipeline dataset: leave out the problems it trained on")
    p.add_argument("--workers", type=int, default=1, help="runs at a time, each pinned to a core of its own")
    p.add_argument("--out", type=Path, default=RESULTS / "scale")
    args = p.parse_args(argv)
    args.undrawn = {}  # "domain/size" -> why the generator drew no problems there (collect_jobs)
    cores = len(os.sched_getaffinity(0))
    if args.problems < 1 or not 1 <= args.workers <= cores or min(args.sizes) <= 0:
        p.error(f"--problems must be at least 1, --workers 1 to {cores} (a core each), --sizes above 0")
    return args


def main(argv: list[str] | None = None) -> int:
    if argv is None and sys.argv[1:2] == ["--run-job"]:
        return child_main(int(sys.argv[2]))
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    log_path = args.out / "rows.jsonl"
    rows = [json.loads(line) for line in log_path.read_text().splitlines()] if log_path.exists() else []
    jobs = collect_jobs(args)
    wanted = {run_key(j) for j in jobs}
    done = {run_key(r) for r in rows}
    todo = [j for j in jobs if run_key(j) not in done]
    print(f"{len(todo)} runs to make ({len(jobs) - len(todo)} of {len(jobs)} already in {log_path})", file=sys.stderr)
    rows += run_grid(todo, log_path, args.workers)
    grid = [judged(r) for r in rows if run_key(r) in wanted]  # this command's grid, whatever else the log holds
    table = scale_summary(grid)
    command = command_line(argv)
    counts = object_counts(args.domains, args.sizes)
    loads = load_range([r["load_average"] for r in grid if r.get("load_average") is not None])
    text = markdown(table, command, args.time_limit, counts, loads)
    text += "".join(f"\nNo problems drawn for {cell}: {why}\n" for cell, why in args.undrawn.items())
    summary = {"command": command, "time_limit_s": args.time_limit, "model_load_counted": False}
    summary.update(object_counts=counts, seed=args.seed, workers=args.workers, undrawn=args.undrawn)
    summary.update(cores=len(os.sched_getaffinity(0)), load_average=loads)
    summary["results"] = table
    write_results(args.out, {"summary.json": summary, "summary.md": text})
    plot_coverage(table, args.out / "coverage.png")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
