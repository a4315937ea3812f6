"""Validity of a trained model on unseen problems, free and state modes: its test split and the reference set.

Usage (what produced bench/results/default_model/)::

    python3 bench/eval_default_model.py --model gideon_cd/lm/default_model \
        --dataset runs/default_model/data/dataset --out bench/results/default_model

Reference problems (``/work/shared/reference/joint-bar`` or ``--reference``) whose
problem key occurs in the model's train or val split are left out and counted, so
every figure is on problems the model never saw. Each plan is one ``plan()`` call
with the defaults (temperature 0, 200 steps; free mode bounded at 1,024 new
tokens). Prints a table; writes one JSON line per plan (``plans.jsonl``) and
``summary.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from common import REFERENCE, RESULTS, command_line, map_logged, seen_keys, write_results

REFERENCE_SETS = {"no-macro": "joint_bar", "macro": "joint_bar_25"}

_MODEL = None


def _init(model: str, threads: int) -> None:
    import torch

    from gideon_cd.lm.loading import load_model

    torch.set_num_threads(threads)
    global _MODEL
    _MODEL = load_model(model)


def _plan_one(job: dict) -> dict:
    from gideon_cd.lm.planning import plan
    from gideon_cd.pddl.task import parse_task

    started = time.perf_counter()
    extra = {"max_new_tokens": job["free_max_new_tokens"]} if job["mode"] == "free" else {}
    task = parse_task(job["domain_text"], job["problem_text"])
    result = plan(task, None, model=_MODEL, mode=job["mode"], max_steps=job["max_steps"], **extra)
    return {
        "set": job["set"],
        "domain": job["domain"],
        "problem": job["name"],
        "mode": job["mode"],
        "valid": bool(result.report.valid),
        "status": str(result.status),  # the plain value (a Status is a StrEnum), as JSON writes it
        "length": len(result.actions),
        "reference_length": job["reference_length"],
        "seconds": round(time.perf_counter() - started, 3),
    }


def collect_jobs(
    dataset: Path, reference: Path | None, modes: list[str], max_steps: int, limit: int | None, free_tokens: int
):
    """The (set, problem, mode) jobs, and how many reference problems were excluded as seen in training."""
    from gideon_cd.data.generator import problem_key_from_text
    from gideon_cd.pddl.plan_text import parse_plan, read_plan
    from gideon_cd.resources import domain_path

    seen = seen_keys(dataset)
    problems = []
    test = json.loads((dataset / "test.json").read_text())
    by_domain = defaultdict(list)
    for i, r in enumerate(test):
        by_domain[r["domain"]].append((f"test[{i}]", r))
    for domain, items in sorted(by_domain.items()):
        for name, r in items[:limit]:
            length = len(parse_plan(r["output"]).actions)
            problems.append(("test/" + domain, domain, name, r["instruction"], r["input"], length))
    excluded = {}
    if reference is not None and reference.is_dir():
        for sub, domain in REFERENCE_SETS.items():
            domain_text = domain_path(domain).read_text()
            files = sorted((reference / sub / "problems").glob("*.pddl"))[:limit]
            excluded[sub] = 0
            plan_dir = reference / sub / ("plans" if sub == "macro" else "plans-val-format")
            for f in files:
                if problem_key_from_text(domain_text, f.read_text()) in seen:
                    excluded[sub] += 1
                    continue
                length = len(read_plan(plan_dir / f.name.replace(".pddl", ".plan")).actions)
                problems.append((f"reference/{sub}", domain, f.name, domain_text, f.read_text(), length))
    jobs = [
        {
            "set": s,
            "domain": d,
            "name": n,
            "domain_text": dt,
            "problem_text": pt,
            "mode": m,
            "max_steps": max_steps,
            "reference_length": rl,
            "free_max_new_tokens": free_tokens,
        }
        for m in modes
        for (s, d, n, dt, pt, rl) in problems
    ]
    return jobs, excluded


def summarise(rows: list[dict]) -> dict:
    table: dict = defaultdict(dict)
    for (s, m), group in sorted(_group(rows).items()):
        statuses: dict[str, int] = defaultdict(int)
        for r in group:
            statuses[r["status"]] += 1
        valid = [r for r in group if r["valid"]]
        table[s][m] = {
            "n": len(group),
            "valid": len(valid),
            "validity": round(len(valid) / len(group), 4),
            "statuses": dict(statuses),
            "mean_seconds": round(sum(r["seconds"] for r in group) / len(group), 3),
            "mean_length_ratio": round(sum(r["length"] / max(r["reference_length"], 1) for r in valid) / len(valid), 3)
            if valid
            else None,
        }
    return dict(table)


def _group(rows):
    groups = defaultdict(list)
    for r in rows:
        groups[(r["set"], r["mode"])].append(r)
    return groups


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", help="the model folder (default: the bundled model)")
    p.add_argument("--dataset", type=Path, required=True, help="the model's DIR/dataset (test split, leak check)")
    p.add_argument("--reference", type=Path, default=REFERENCE)
    p.add_argument("--modes", default="state,free")
    p.add_argument("--max-steps", type=int, default=200)
    p.add_argument(
        "--free-max-new-tokens",
        type=int,
        default=1024,
        help="token bound in free mode (above the longest reference plan; constrained modes stop at --max-steps)",
    )
    p.add_argument("--limit", type=int, help="at most this many problems per set (quick checks)")
    p.add_argument(
        "--sets", default="test,reference/no-macro,reference/macro", help="which sets to plan (comma-separated)"
    )
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--threads", type=int, default=1, help="torch threads per worker")
    p.add_argument("--out", type=Path, default=RESULTS / "default_model")
    args = p.parse_args(argv)

    jobs, excluded = collect_jobs(
        args.dataset, args.reference, args.modes.split(","), args.max_steps, args.limit, args.free_max_new_tokens
    )
    wanted = args.sets.split(",")
    jobs = [j for j in jobs if any(j["set"] == w or j["set"].startswith(w + "/") for w in wanted)]
    args.out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    with ProcessPoolExecutor(args.workers, initializer=_init, initargs=(args.model, args.threads)) as pool:
        rows = map_logged(pool, _plan_one, jobs, args.out / "plans.jsonl")
    table = summarise(rows)
    summary = {
        "model": args.model or "bundled",
        "dataset": str(args.dataset),
        "command": command_line(argv),
        "excluded_reference_seen_in_training": excluded,
        "max_steps": args.max_steps,
        "free_max_new_tokens": args.free_max_new_tokens,
        "wall_seconds": round(time.perf_counter() - started, 1),
        "results": table,
    }
    write_results(args.out, {"summary.json": summary})
    print(f"{'set':<22} {'mode':<6} {'n':>4} {'valid':>7}  statuses")
    for s, modes in table.items():
        for m, t in modes.items():
            print(f"{s:<22} {m:<6} {t['n']:>4} {t['validity']:>7.1%}  {t['statuses']}")
    print(f"excluded reference problems seen in training: {excluded}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
