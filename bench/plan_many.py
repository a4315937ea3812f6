"""Default ``plan_many(problems)`` against the default serial ``plan()`` loop: same problems, same run, same plans.

Usage (what produced bench/results/plan_many/default/)::

    python3 bench/plan_many.py --problems 40 --torch --out bench/results/plan_many/default

The problems are joint-bar problems from our generator (``dpgc/joint_bar.json``, ``--seed``);
state mode, greedy, the options' defaults. The baseline is the loop a user writes first,
``[gideon_cd.plan(task) for task in tasks]`` (after one untimed call, which loads the default
model), against ``gideon_cd.plan_many(tasks)`` with its defaults (its worker count chosen by
:func:`gideon_cd.lm.workers.default_workers`, recorded), and ``plan_many(tasks, workers=1)``
(one process, its rows batched) at each of ``--batch-sizes``. ``--torch`` adds the serial loop
and ``plan_many`` with ``model=load_model(device="cpu")`` (transformers, ``--torch-threads``
torch threads), what the defaults ran before 2026-12-24.

Everything is measured from outside the package: wall seconds, CPU seconds of this process and
of the worker processes that ended (the workers are waited for before ``plan_many`` returns),
plans/s and their ratio to the baseline's, valid plans, and how many plans are identical
(actions and status) to the baseline's. On a machine shared with other work the wall-clock
ratio of the workers' row depends on the cores left free; CPU seconds do not.
Writes ``results.json`` and ``table.md`` to ``--out``.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import time
from pathlib import Path

from common import RESULTS, command_line, commit, cpu_seconds, markdown_table, today, write_results

import gideon_cd
from gideon_cd.data.generator import generate_problems
from gideon_cd.lm.options import PlanOptions
from gideon_cd.lm.workers import default_workers
from gideon_cd.pddl.task import parse_task
from gideon_cd.resources import domain_path, dpgc_dir


def joint_bar_tasks(count: int, seed: int) -> list:
    domain = domain_path("joint_bar")
    text = domain.read_text()
    generated = generate_problems(domain, Path(dpgc_dir()) / "joint_bar.json", count, seed=seed)
    return [parse_task(text, g.text) for g in generated]


def measure(label: str, run, tasks: list) -> tuple[dict, list]:
    """``run(tasks)`` timed from outside: wall and CPU seconds (workers included), plans/s, valid plans, tokens."""
    wall, cpu = time.perf_counter(), cpu_seconds()
    results = run(tasks)
    wall, cpu = time.perf_counter() - wall, cpu_seconds() - cpu
    row = {
        "run": label,
        "plans": len(results),
        "wall_s": round(wall, 3),
        "cpu_s": round(cpu, 3),
        "plans_per_s": round(len(results) / wall, 4),
        "plans_per_cpu_s": round(len(results) / cpu, 4),
        "valid": sum(r.report.valid for r in results),
        "tokens_generated": sum(r.tokens_generated for r in results),
    }
    return row, results


def table(rows: list[dict], baseline: dict, torch_serial: dict | None) -> str:
    header = ["run", "plans", "wall s", "plans/s", "x serial default (wall)", "x serial default (CPU)", "valid"]
    header += ["identical to serial default"] + (["x serial transformers (wall)"] if torch_serial else [])
    lines = []
    for r in rows:
        cells = [
            r["run"],
            r["plans"],
            f"{r['wall_s']:.1f}",
            f"{r['plans_per_s']:.3f}",
            f"{r['plans_per_s'] / baseline['plans_per_s']:.2f}",
            f"{r['plans_per_cpu_s'] / baseline['plans_per_cpu_s']:.2f}",
            f"{r['valid']}/{r['plans']}",
            f"{r['identical']}/{r['plans']}",
        ]
        if torch_serial:
            cells.append(f"{r['plans_per_s'] / torch_serial['plans_per_s']:.2f}")
        lines.append(cells)
    return markdown_table(header, lines, right=(1, 2, 3, 4, 5))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", type=int, default=40)
    parser.add_argument("--seed", type=int, default=2026, help="the generator's seed")
    parser.add_argument("--batch-sizes", default="32", help="plan_many(workers=1) at each of these batch sizes")
    parser.add_argument("--torch", action="store_true", help="also the transformers loop and plan_many")
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=RESULTS / "plan_many" / "default")
    args = parser.parse_args()
    tasks = joint_bar_tasks(args.problems, args.seed)
    workers = default_workers(tasks, None, "state", PlanOptions())
    gideon_cd.plan(tasks[0])  # untimed: loads the default model, which the loop then keeps
    baseline, serial = measure("serial default plan()", lambda ts: [gideon_cd.plan(t) for t in ts], tasks)
    rows, torch_serial = [baseline], None
    print(json.dumps(baseline), flush=True)

    def add(label: str, run) -> dict:
        row, results = measure(label, run, tasks)
        row["identical"] = sum(a.actions == b.actions and a.status == b.status for a, b in zip(serial, results))
        rows.append(row)
        print(json.dumps(row), flush=True)
        return row

    baseline["identical"] = len(tasks)
    add(f"default plan_many() ({workers} workers)", gideon_cd.plan_many)
    for size in (int(s) for s in args.batch_sizes.split(",")):
        one_process = functools.partial(gideon_cd.plan_many, workers=1, batch_size=size)
        add(f"plan_many(workers=1, batch_size={size})", one_process)
    if args.torch:
        import torch

        torch.set_num_threads(args.torch_threads)  # this script owns its process
        loaded = gideon_cd.load_model(device="cpu")
        gideon_cd.plan(tasks[0], model=loaded)
        torch_serial = add("serial plan(model=load_model())", lambda ts: [gideon_cd.plan(t, model=loaded) for t in ts])
        add("plan_many(model=load_model())", lambda ts: gideon_cd.plan_many(ts, loaded))
    summary = {
        "date": today(),
        "commit": commit(),
        "command": command_line(),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end",
        "environment_threads": {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")},
        "default_workers": workers,
        "torch_threads": args.torch_threads if args.torch else None,
        "problems": {"domain": "joint_bar", "generator": "dpgc/joint_bar.json", "seed": args.seed, "count": len(tasks)},
        "rows": rows,
        "target": {"default_plan_many_x_serial_default_at_least": 4.0},
    }
    text = table(rows, baseline, torch_serial)
    text += (
        f"\n{len(tasks)} joint-bar problems (generator seed {args.seed}), state mode, greedy, the defaults; "
        f"default workers here: {workers}; {summary['date']}, commit {summary['commit']}, load average "
        f"{os.getloadavg()[0]:.1f} at the end.\n"
    )
    write_results(args.out, {"results.json": summary, "table.md": text})
    print(text)


if __name__ == "__main__":
    main()
