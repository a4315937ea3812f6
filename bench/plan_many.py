"""Throughput of plan_many() and of the lite runtime against the serial plan() loop, same problems, same run.

Usage (what produced bench/results/plan_many/)::

    python3 bench/plan_many.py --problems 200 --batch-sizes 4,8,16,32 --out bench/results/plan_many

The problems are joint-bar problems from our generator (``dpgc/joint_bar.json``,
``--seed``, the held-out style of the evaluation split); the model is the bundled
default one (``--model``), state mode, greedy, 200 steps. First every problem is
planned with ``plan()`` one at a time, then with ``plan_many`` at each batch size, then
with ``plan()`` one at a time on the lite runtime (:mod:`gideon_cd.lm.lite`, numpy, one
BLAS thread), then with ``plan_many`` on the lite runtime at each of ``--lite-batch-sizes``
(``--no-lite`` leaves both out), and once more at the first of those sizes with no
cache kept from one step to the next (every step prompt read whole), which is what
keeping each plan's cache saves. ``--workers N`` (N > 1) adds the serial loop with N torch
threads (the whole machine's cores, the fair baseline for the next rows) and ``plan_many``
with N worker processes (:mod:`gideon_cd.lm.workers`) at the last torch batch size and at the
last lite batch size.
Reported per run: plans/s and its ratio to the serial loop (wall clock, and per CPU
second of this process and its workers, which other load on the machine does not change), valid
plans, how many plans are identical to the serial ones, generated tokens per CPU
second (one thread: per core), and the share of the time spent in the model's
forward pass. Also measured: the token prefix that consecutive step prompts of a plan
share (what caching the prompt prefix across steps could save). Writes
``results.json`` and ``table.md`` to ``--out``.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import platform
import resource
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # the lite runtime's BLAS, read when numpy loads: one thread

import torch  # noqa: E402

from gideon_cd.data.generator import generate_problems  # noqa: E402
from gideon_cd.lm import lite as lite_module  # noqa: E402
from gideon_cd.lm.batch import plan_many  # noqa: E402
from gideon_cd.lm.lite import load_lite_model  # noqa: E402
from gideon_cd.lm.loading import load_model  # noqa: E402
from gideon_cd.lm.planning import plan  # noqa: E402
from gideon_cd.lm.prompts import build_prompt  # noqa: E402
from gideon_cd.lm.recognition import model_view  # noqa: E402
from gideon_cd.pddl.simulator import Simulator  # noqa: E402
from gideon_cd.pddl.task import parse_task  # noqa: E402
from gideon_cd.resources import domain_path, dpgc_dir  # noqa: E402


class ForwardTimer:
    """Wraps a model's forward passes (``forward``, and the lite runtime's ``forward_rows``): seconds (wall and
    CPU) and calls spent inside them."""

    def __init__(self, model) -> None:
        self.model = model
        self.wall = self.cpu = 0.0
        self.calls = 0
        for name in ("forward", "forward_rows"):
            if hasattr(model, name):
                setattr(model, name, functools.partial(self.timed, getattr(model, name)))

    def timed(self, inner, *args, **kwargs):
        wall, cpu = time.perf_counter(), time.process_time()
        try:
            return inner(*args, **kwargs)
        finally:
            self.wall += time.perf_counter() - wall
            self.cpu += time.process_time() - cpu
            self.calls += 1

    @contextlib.contextmanager
    def unwrapped(self):
        """The model without the wrappers while inside (worker processes get it pickled, and could not load them)."""
        wrapped = {name: vars(self.model).pop(name) for name in ("forward", "forward_rows") if name in vars(self.model)}
        try:
            yield
        finally:
            vars(self.model).update(wrapped)

    def reset(self) -> None:
        self.wall = self.cpu = 0.0
        self.calls = 0


def joint_bar_tasks(count: int, seed: int) -> list:
    domain = domain_path("joint_bar")
    text = domain.read_text()
    generated = generate_problems(domain, Path(dpgc_dir()) / "joint_bar.json", count, seed=seed)
    return [parse_task(text, g.text) for g in generated]


def cpu_seconds() -> float:
    """CPU time of this process and of its finished children (plan_many's workers are waited for when it returns)."""
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def measure(  # noqa: PLR0913 -- the run's label and each of its settings
    label: str, batch_size: int | None, tasks, loaded, timer: ForwardTimer, max_steps: int, workers: int = 1
) -> tuple:
    timer.reset()
    wall, cpu = time.perf_counter(), cpu_seconds()
    if batch_size is None:
        results = [plan(task, None, loaded, "state", max_steps=max_steps) for task in tasks]
    else:
        results = plan_many(tasks, loaded, "state", batch_size=batch_size, max_steps=max_steps, workers=workers)
    wall, cpu = time.perf_counter() - wall, cpu_seconds() - cpu
    tokens = sum(r.tokens_generated for r in results)
    row = {
        "run": label,
        "batch_size": batch_size,
        "workers": workers,
        "torch_threads": torch.get_num_threads(),
        "plans": len(results),
        "wall_s": round(wall, 3),
        "cpu_s": round(cpu, 3),
        "plans_per_s": round(len(results) / wall, 4),
        "plans_per_cpu_s": round(len(results) / cpu, 4),
        "valid": sum(r.report.valid for r in results),
        "tokens_generated": tokens,
        "tokens_per_cpu_s": round(tokens / cpu, 1),
        "forward_calls": timer.calls,  # the workers' forward passes are not seen from here
        "forward_share_wall": round(timer.wall / wall, 3) if workers == 1 else None,
        "forward_share_cpu": round(timer.cpu / cpu, 3) if workers == 1 else None,
    }
    return row, results


def shared_prefix(tasks, results, loaded, plans: int = 20) -> dict:
    """Tokens that consecutive step prompts of a plan share from their start, against their length."""
    shared, lengths = [], []
    for task, result in list(zip(tasks, results))[:plans]:
        view = model_view(task, loaded)
        user_sim, model_sim = Simulator(task), Simulator(view.task)
        state, before = user_sim.initial_state, None
        for action in result.actions:  # the user's names; the prompt is in the model's (canonical) ones
            model_state = view.state_to_model(state)
            prompt = build_prompt(view.task, loaded.prompt_format, model_state, model_sim, view.constant_facts)
            ids = loaded.tokenizer(prompt)["input_ids"]
            if before is not None:
                same = [a == b for a, b in zip(ids, before)]
                shared.append(same.index(False) if False in same else len(same))
            lengths.append(len(ids))
            before, state = ids, user_sim.apply(state, action)
    return {
        "step_prompts": len(lengths),
        "mean_prompt_tokens": round(statistics.mean(lengths), 1) if lengths else None,
        "mean_shared_prefix_tokens": round(statistics.mean(shared), 1) if shared else None,
    }


def table(rows: list[dict], serial: dict) -> str:
    head = (
        "| run | plans | wall s | plans/s | x serial (wall) | x serial (CPU) | valid | identical to serial "
        "| tokens/CPU s | forward share (CPU) |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for r in rows:
        lines.append(
            f"| {r['run']} | {r['plans']} | {r['wall_s']:.1f} | {r['plans_per_s']:.3f} "
            f"| {r['plans_per_s'] / serial['plans_per_s']:.2f} "
            f"| {r['plans_per_cpu_s'] / serial['plans_per_cpu_s']:.2f} "
            f"| {r['valid']}/{r['plans']} | {r['identical']}/{r['plans']} | {r['tokens_per_cpu_s']:.0f} "
            f"| {'n/a' if r['forward_share_cpu'] is None else format(r['forward_share_cpu'], '.0%')} |"
        )
    return head + "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", type=int, default=200)
    parser.add_argument("--seed", type=int, default=2026, help="the generator's seed")
    parser.add_argument("--batch-sizes", default="4,8,16,32")
    parser.add_argument("--max-steps", type=int, default=200)
    parser.add_argument("--model", default=None, help="default: the bundled model")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "plan_many")
    parser.add_argument("--lite-batch-sizes", default="16,32,64")
    parser.add_argument("--no-lite", action="store_true", help="leave out the lite runtime's rows")
    parser.add_argument(
        "--workers",
        type=int,
        default=1,
        help="> 1: also the serial loop with that many torch threads, and plan_many with that many worker processes",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    loaded = load_model(args.model, device=args.device)
    tasks = joint_bar_tasks(args.problems, args.seed)
    timer = ForwardTimer(loaded.model)
    plan(tasks[0], None, loaded, "state", max_steps=args.max_steps)  # warm-up, not timed
    serial, serial_results = measure("serial plan()", None, tasks, loaded, timer, args.max_steps)
    serial["identical"] = len(tasks)
    rows = [serial]
    print(json.dumps(serial), flush=True)

    def add(label: str, batch_size: int | None, model, model_timer: ForwardTimer, workers: int = 1) -> None:
        row, results = measure(label, batch_size, tasks, model, model_timer, args.max_steps, workers)
        row["identical"] = sum(a.actions == b.actions for a, b in zip(serial_results, results))
        rows.append(row)
        print(json.dumps(row), flush=True)

    if args.workers > 1:  # the serial loop given every core, the baseline for the rows with workers
        torch.set_num_threads(args.workers)
        add(f"serial plan(), {args.workers} torch threads", None, loaded, timer)
        torch.set_num_threads(args.threads)
    sizes = [int(s) for s in args.batch_sizes.split(",")]
    for size in sizes:
        add(f"plan_many batch {size}", size, loaded, timer)
    if args.workers > 1:
        with timer.unwrapped():
            add(f"plan_many batch {sizes[-1]}, {args.workers} workers", sizes[-1], loaded, timer, args.workers)
    if not args.no_lite:  # the same serial loop on the numpy runtime (gideon_cd.lm.lite), no torch in the way
        lite = load_lite_model(args.model)
        lite_timer = ForwardTimer(lite.model)
        plan(tasks[0], None, lite, "state", max_steps=args.max_steps)
        lite_runs = [("serial plan(), lite runtime", None)]
        lite_runs += [(f"plan_many batch {n}, lite runtime", int(n)) for n in args.lite_batch_sizes.split(",")]
        lite_runs.append((f"{lite_runs[1][0]}, no cache kept between steps", lite_runs[1][1]))
        if args.workers > 1:
            largest = lite_runs[-2][1]
            lite_runs.append((f"plan_many batch {largest}, lite runtime, {args.workers} workers", largest))
        for label, size in lite_runs:
            if "no cache kept" in label:  # every row's next prompt shares nothing with its cache
                kept = lite_module._shared_prefix
                lite_module._shared_prefix = lambda held, prompt: 0
            with lite_timer.unwrapped() if "workers" in label else contextlib.nullcontext():
                add(label, size, lite, lite_timer, args.workers if "workers" in label else 1)
            if "no cache kept" in label:
                lite_module._shared_prefix = kept
    summary = {
        "command": " ".join(["python3", "bench/plan_many.py", *sys.argv[1:]]),
        "model": loaded.name,
        "device": args.device,
        "torch_threads": args.threads,
        "machine": f"{platform.machine()}, {platform.processor() or platform.system()}",
        "problems": {"domain": "joint_bar", "generator": "dpgc/joint_bar.json", "seed": args.seed, "count": len(tasks)},
        "max_steps": args.max_steps,
        "rows": rows,
        "prompt_prefix": shared_prefix(tasks, serial_results, loaded),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(summary, indent=2) + "\n")
    text = table(rows, serial)
    prefix = summary["prompt_prefix"]
    text += (
        f"\n{len(tasks)} joint-bar problems (generator seed {args.seed}), state mode, greedy, "
        f"{args.threads} torch thread(s), device {args.device}. Consecutive step prompts share "
        f"{prefix['mean_shared_prefix_tokens']} of their {prefix['mean_prompt_tokens']} tokens from the start.\n"
    )
    (args.out / "table.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
