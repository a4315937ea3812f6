"""Every bundled domain, at training sizes and larger, in our names and renamed: a model against Fast Downward.

Usage (bench/train_default_model.sh step 5 has the commands that produced bench/results/domains/)::

    python3 bench/eval_domains.py --dataset runs/default_model/dataset --out bench/results/domains/1x

For each bundled domain, three kinds of problem the model never saw:

- ``1x``: the first ``--n`` problems of that domain in the model's test split (training sizes);
- ``2x``, ``3x`` (``--factors``): ``--n`` problems drawn from the domain's own generator config
  with every ranged pool fixed at that multiple of its largest count (``scaled_sizes``), so
  larger than any training problem (joint-bar's sizes are fixed, so it has ``1x`` only);
- ``renamed``: each ``1x`` problem as a random copy of domain and problem (every predicate,
  action, type and object a random word, random case, every order shuffled:
  :func:`gideon_cd.pddl.obfuscation.random_copy`), planned in state mode.

Solvers: the model in each of ``--modes`` (``plan()``, temperature 0), the no-model baselines
(``random``: state mode's masking and loop avoidance with a random choice instead of the model;
``random-helpful``: the same under state mode's helpful-action pruning, so what the model adds
beyond the pruning; both with the model's ``--max-steps``, which ``--scale-steps`` multiplies
by the set's size factor, 3x for ``3x``) and Fast Downward lama-first,
all under one ``--time-limit``; every plan is checked by the
validator. Plan lengths are reported against Fast Downward's on the same problem, and search
mode's expanded nodes against Fast Downward's. The model's plans are ``plan()``'s, shortened
(:func:`gideon_cd.pddl.shorten.shorten_plan`), and so are the no-model walks' (not Fast
Downward's); each row keeps the length as written too (``written``; ``--no-shorten``: neither
is shortened). Writes ``rows.jsonl`` (one line per plan, as it
finishes: an interrupted run keeps what it did, and a rerun skips rows already there),
``summary.json`` and ``summary.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import sys
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from common import RESULTS, command_line, drawn_problems, map_logged, markdown_table, seen_keys, write_results

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # the lite runtime: one BLAS thread a worker
DOMAINS = ("blocksworld", "gripper", "logistics", "ferry", "miconic", "spanner", "joint_bar", "joint_bar_25")
FIXED_SIZES = {"joint_bar", "joint_bar_25"}  # one chain of 4 links: nothing to scale
NO_MODEL = ("random", "random-helpful")  # the no-model rows: 1x both, larger sets the pruned walk only

_MODEL = None


def _init(model: str, threads: int, runtime: str) -> None:
    """A worker's model: on the lite runtime (numpy; the modes here are greedy state and search) or torch."""
    global _MODEL
    if runtime == "lite":
        from gideon_cd.lm.lite import load_lite_model

        _MODEL = load_lite_model(model)
        return
    import torch

    from gideon_cd.lm.loading import hide_loading_bars, load_model

    torch.set_num_threads(threads)
    hide_loading_bars()
    _MODEL = load_model(model)


def run_job(job: dict) -> dict:
    """One problem with one solver: the row of ``rows.jsonl``."""
    from gideon_cd.errors import GideonError
    from gideon_cd.lm.planning import plan
    from gideon_cd.pddl.task import parse_task
    from gideon_cd.planners import get_planner

    task = parse_task(job["domain_text"], job["problem_text"])
    started = time.perf_counter()
    row = {k: job[k] for k in ("domain", "set", "problem", "solver")}
    if job["solver"] in NO_MODEL or job["solver"] == "fast-downward":
        options = {"max_steps": job["max_steps"], "shorten": job["shorten"]} if job["solver"] in NO_MODEL else {}
        result = get_planner(job["solver"], **options).solve(task, time_limit=job["time_limit"])
        row.update(valid=result.solved, status=result.status, length=len(result.plan or []))
        if "written" in result.stats:  # the no-model walks: shortened as plan() shortens the model's plans
            row["written"] = result.stats["written"]
        row["nodes"] = result.stats.get("expanded")
    else:
        try:
            result = plan(
                task,
                model=_MODEL,
                mode=job["solver"],
                max_steps=job["max_steps"],
                time_limit=job["time_limit"],
                shorten=job["shorten"],
            )
        except GideonError as err:  # a domain the model does not know: a row, not a crash of the run
            row.update(valid=False, status="refused", length=0, nodes=None, message=str(err))
        else:
            row.update(valid=bool(result.report.valid), status=str(result.status), length=len(result.actions))
            row["written"] = result.shortened_from or len(result.actions)  # the plan as the model wrote it
            row["nodes"] = result.search.nodes_expanded if result.search else None
    row["seconds"] = round(time.perf_counter() - started, 3)
    return row


def problems_of(domain: str, args: argparse.Namespace, seen: set[str]) -> list[tuple[str, str, str, str]]:
    """(set, name, domain text, problem text) of one domain: its test problems, larger ones, renamed copies."""
    from gideon_cd.pddl.obfuscation import random_copy
    from gideon_cd.pddl.task import parse_task
    from gideon_cd.resources import domain_path

    text = domain_path(domain).read_text()
    test = [r for r in json.loads((args.dataset / "test.json").read_text()) if r["domain"] == domain][: args.n]
    out = [("1x", f"test[{i}]", r["instruction"], r["input"]) for i, r in enumerate(test)]
    if domain not in FIXED_SIZES:
        for factor in args.factors:
            drawn = drawn_problems(domain, factor, args.n, args.seed)
            out += [(f"{factor}x", g.name, text, g.text) for g in drawn if g.key not in seen]
    if args.renamed:
        for i, r in enumerate(test):
            copy = random_copy(parse_task(r["instruction"], r["input"]), random.Random(f"{domain}/{i}"))
            out.append(("renamed", f"test[{i}]", copy.domain, copy.problem))
    return out


def collect_jobs(args: argparse.Namespace) -> list[dict]:
    seen = seen_keys(args.dataset)
    jobs = []
    for domain in args.domains:
        for set_name, name, domain_text, problem_text in problems_of(domain, args, seen):
            solvers = ["state"] if set_name == "renamed" else [*args.modes, "fast-downward"]
            if args.no_model and set_name != "renamed":
                solvers += NO_MODEL if set_name == "1x" else NO_MODEL[1:]
            for solver in solvers:
                job = {"domain": domain, "set": set_name, "problem": name, "solver": solver}
                job.update(domain_text=domain_text, problem_text=problem_text)
                job.update(time_limit=args.time_limit, max_steps=step_limit(args, set_name), shorten=args.shorten)
                jobs.append(job)
    return jobs


def step_limit(args: argparse.Namespace, set_name: str) -> int:
    """``--max-steps``, times the set's size factor with ``--scale-steps`` (``3x``: three times)."""
    factor = int(set_name[:-1]) if set_name[:-1].isdigit() and set_name.endswith("x") else 1
    return args.max_steps * (factor if args.scale_steps else 1)


def summarise(rows: list[dict]) -> dict:
    """Per (domain, set, solver): validity, statuses, median seconds, length and nodes against Fast Downward's."""
    fd = {(r["domain"], r["set"], r["problem"]): r for r in rows if r["solver"] == "fast-downward" and r["valid"]}
    groups = defaultdict(list)
    for r in rows:
        groups[(r["domain"], r["set"], r["solver"])].append(r)
    table = {}
    for (domain, set_name, solver), group in sorted(groups.items()):
        statuses = defaultdict(int)
        for r in group:
            statuses[r["status"]] += 1
        reference = "1x" if set_name == "renamed" else set_name
        pairs = [(r, fd.get((domain, reference, r["problem"]))) for r in group if r["valid"]]
        ratios = [r["length"] / max(f["length"], 1) for r, f in pairs if f]
        written = [r.get("written", r["length"]) / max(f["length"], 1) for r, f in pairs if f]
        nodes = [(r["nodes"], f["nodes"]) for r, f in pairs if f and r["nodes"] is not None and f["nodes"]]
        table[f"{domain}/{set_name}/{solver}"] = {
            "domain": domain,
            "set": set_name,
            "solver": solver,
            "n": len(group),
            "valid": sum(r["valid"] for r in group),
            "validity": round(sum(r["valid"] for r in group) / len(group), 4),
            "statuses": dict(statuses),
            "median_seconds": round(statistics.median(r["seconds"] for r in group), 3),
            "mean_length_vs_fd": round(statistics.mean(ratios), 3) if ratios else None,
            "median_length_vs_fd": round(statistics.median(ratios), 3) if ratios else None,
            "median_written_vs_fd": round(statistics.median(written), 3) if written else None,
            "median_nodes": statistics.median(n for n, _ in nodes) if nodes else None,
            "median_fd_nodes": statistics.median(f for _, f in nodes) if nodes else None,
        }
    return table


def markdown(table: dict, command: str) -> str:
    head = ["domain", "set", "solver", "n", "valid", "length / FD", "median", "as written, median", "median s"]
    head += ["nodes (FD)", "statuses"]
    cells = []
    for t in table.values():
        ratio, median, written = (
            "" if t.get(k) is None else f"{t[k]:.2f}x"
            for k in ("mean_length_vs_fd", "median_length_vs_fd", "median_written_vs_fd")
        )
        nodes = "" if t["median_nodes"] is None else f"{t['median_nodes']:g} ({t['median_fd_nodes']:g})"
        statuses = ", ".join(f"{k} {v}" for k, v in sorted(t["statuses"].items()))
        cells.append([t["domain"], t["set"], t["solver"], t["n"], f"{t['validity']:.0%}", ratio, median, written])
        cells[-1] += [f"{t['median_seconds']:.2f}", nodes, statuses]
    return f"`{command}`\n\n" + markdown_table(head, cells, right=range(3, 10))


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", help="the model folder (default: the bundled model)")
    p.add_argument("--dataset", type=Path, required=True, help="the model's DIR/dataset (test split, leak check)")
    p.add_argument("--domains", default=",".join(DOMAINS))
    p.add_argument("--modes", default="state,search")
    p.add_argument("--factors", default="2,3", help="sizes beyond training, as multiples of the largest count")
    p.add_argument("--n", type=int, default=20, help="problems per domain and set")
    p.add_argument("--no-renamed", dest="renamed", action="store_false")
    p.add_argument("--no-no-model", dest="no_model", action="store_false", help="leave out the random baseline")
    p.add_argument("--time-limit", type=float, default=60.0)
    p.add_argument("--max-steps", type=int, default=300)
    p.add_argument("--scale-steps", action="store_true", help="give the 2x and 3x sets two and three times --max-steps")
    p.add_argument(
        "--no-shorten",
        dest="shorten",
        action="store_false",
        help="report the model's and the no-model walks' plans as written, not shortened as plan() shortens them",
    )
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--threads", type=int, default=1, help="torch threads per worker")
    p.add_argument("--runtime", choices=("lite", "torch"), default="lite", help="how the model runs (default lite)")
    p.add_argument("--out", type=Path, default=RESULTS / "domains")
    args = p.parse_args(argv)
    args.domains = args.domains.split(",")
    args.modes = [m for m in args.modes.split(",") if m]
    args.factors = [int(f) for f in args.factors.split(",") if f]
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    log_path = args.out / "rows.jsonl"
    rows = [json.loads(line) for line in log_path.read_text().splitlines()] if log_path.exists() else []
    done = {(r["domain"], r["set"], r["problem"], r["solver"]) for r in rows}
    jobs = [j for j in collect_jobs(args) if (j["domain"], j["set"], j["problem"], j["solver"]) not in done]
    print(f"{len(jobs)} plans to make ({len(rows)} already in {log_path})", file=sys.stderr, flush=True)
    settings = (args.model, args.threads, args.runtime)
    with ProcessPoolExecutor(args.workers, initializer=_init, initargs=settings) as pool:
        rows += map_logged(pool, run_job, jobs, log_path, append=True)
    table = summarise(rows)
    command = command_line(argv)
    summary = {"model": args.model or "bundled", "command": command, "time_limit_s": args.time_limit, "results": table}
    text = markdown(table, command)
    write_results(args.out, {"summary.json": summary, "summary.md": text})
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
