"""``gideon-cd bench``: models in each decoding mode and classical planners on a test split."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from gideon_cd.commands.threads import add_threads_option, use_torch_threads
from gideon_cd.decoding.modes import MODES
from gideon_cd.errors import GideonError

DEFAULT_OUT = Path("runs/bench/latest")


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "bench",
        help="benchmark models (free, grammar, state decoding) and classical planners on a test split",
        description="Run every problem of an Alpaca split with each model in each mode and with each baseline "
        "planner under one time limit; validate every plan; write results.jsonl, summary.json, summary.md and "
        "PNG plots to --out. Rerunning with the same --out resumes.",
    )
    p.add_argument("--data", type=Path, required=True, help="Alpaca split (JSON array), e.g. DIR/dataset/test.json")
    p.add_argument(
        "--model",
        action="append",
        metavar="M",
        help="model folder, hub id, or folder of checkpoint-N (repeatable; default: the bundled model)",
    )
    p.add_argument(
        "--modes",
        default=",".join(MODES),
        help="comma-separated decoding modes, or 'none'; search+anytime: search that goes on after its first plan "
        "for shorter ones until --time-limit",
    )
    p.add_argument(
        "--baselines",
        default=None,
        help="comma-separated planners, or 'none' (default: those of fast-downward,builtin,probe that can run here)",
    )
    p.add_argument("--limit", type=int, metavar="N", help="only the first N problems")
    p.add_argument("--time-limit", type=float, default=60.0, metavar="S", help="seconds per problem and solver")
    p.add_argument("--memory-limit", type=int, default=2048, metavar="MB", help="memory limit of the planners")
    p.add_argument("--max-steps", type=int, default=200, help="most actions a model may write")
    p.add_argument("--temperature", type=float, default=0.0, help="sampling temperature (0: greedy)")
    p.add_argument("--device", help="torch device for the models (default: cuda when present, else cpu)")
    p.add_argument(
        "--batch-size",
        type=int,
        default=None,
        metavar="N",
        help="problems a model plans together, their rows decoded in one batch (default: gideon_cd.lm.batch's "
        "DEFAULT_BATCH_SIZE, measured in bench/results/plan_many; 1: one at a time)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        metavar="N",
        help="processes the models' problems are shared among, one core each (default 1; on a 2-core machine "
        "2 workers planned 200 problems 1.4x as fast as one process, bench/results/plan_many/workers)",
    )
    p.add_argument("--no-val", action="store_true", help="do not consult VAL's Validate even when it is on PATH")
    p.add_argument(
        "--no-shorten",
        dest="shorten",
        action="store_false",
        help="score the models' and no-model walks' plans as written, not shortened as plan() gives them",
    )
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"results folder (default: {DEFAULT_OUT})")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_threads_option(p)
    return p


def _names(value: str) -> list[str]:
    value = value.strip()
    if value.lower() == "none" or not value:
        return []
    return [v.strip() for v in value.split(",") if v.strip()]


def _baselines(value: str | None) -> list[str]:
    if value is not None:
        return _names(value)
    from gideon_cd.benchmark import BASELINES
    from gideon_cd.planners import available_planners

    here = set(available_planners())
    chosen = [b for b in BASELINES if b in here]
    missing = [b for b in BASELINES if b not in here]
    if missing:
        print(f"note: skipping baselines that cannot run here: {', '.join(missing)}", file=sys.stderr)
    return chosen


def run(args: argparse.Namespace) -> int:
    from gideon_cd.benchmark import BenchConfig, RunSettings, expand_models, run_benchmark
    from gideon_cd.benchmark.solvers import check_bench_mode
    from gideon_cd.benchmark.val import find_validate

    checked = (
        ("--limit", args.limit, 1),
        ("--max-steps", args.max_steps, 1),
        ("--batch-size", args.batch_size, 1),
        ("--workers", args.workers, 1),
    )
    for name, value, low in checked:
        if value is not None and value < low:
            raise GideonError(f"{name} must be at least {low}")
    if args.time_limit <= 0:
        raise GideonError("--time-limit must be positive")
    modes = [check_bench_mode(m) for m in _names(args.modes)]
    config = BenchConfig(
        data=args.data,
        out=args.out,
        models=expand_models(args.model) if modes else [],
        modes=tuple(modes),
        baselines=tuple(_baselines(args.baselines)),
        settings=RunSettings(
            time_limit=args.time_limit,
            memory_limit_mb=args.memory_limit,
            max_steps=args.max_steps,
            temperature=args.temperature,
            validate_exe=None if args.no_val else find_validate(),
            shorten=args.shorten,
        ),
        limit=args.limit,
        device=args.device,
        **({} if args.batch_size is None else {"batch_size": args.batch_size}),
        workers=args.workers,
        command="gideon-cd " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["bench"] else None,
    )
    if not config.models and not config.baselines:
        raise GideonError("nothing to run: no modes and no baselines")
    if config.models:
        from gideon_cd.lm.loading import hide_loading_bars

        hide_loading_bars()  # the benchmark's own progress bar, not one per checkpoint loaded
        use_torch_threads(args.threads)  # one thread: timings that other jobs on the machine disturb least
    outcome = run_benchmark(config, progress=not args.quiet)
    print(f"{outcome.ran} runs done, {outcome.skipped} already in {args.out / 'results.jsonl'}")
    for s in outcome.summary["solvers"]:
        print(f"{s['solver']:>28}: {s['valid']}/{s['problems']} valid ({s['validity_pct']:.1f}%)")
    print(f"tables: {args.out / 'summary.md'}")
    return 0
