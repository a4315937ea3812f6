"""``gideon-cd pipeline``: build, resume or grow a train/val/test dataset from domains and DPGC configs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gideon_cd.errors import GideonError


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "pipeline",
        help="generate problems, solve them, and write Alpaca train/val/test splits (resumable)",
        description="SPEC is a bundled domain name (domains/NAME + dpgc/NAME.json) or DOMAIN.pddl:CONFIG.json, "
        "optionally with =COUNT for a fixed quota. Rerun the same command to resume after an interruption.",
    )
    p.add_argument("specs", nargs="+", metavar="SPEC")
    p.add_argument("--total", type=int, help="number of data points over all domains")
    p.add_argument("--add", type=int, metavar="N", help="grow an existing dataset by N data points")
    p.add_argument("--split", default="0.8,0.1,0.1", help="train,val,test fractions (default 0.8,0.1,0.1)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--planner", default="fast-downward", help="planner name (default fast-downward)")
    p.add_argument("--workers", type=int, default=0, help="parallel planner processes (default: all cores)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--time-limit", type=float, default=60.0, help="seconds per problem (default 60)")
    p.add_argument("--memory-limit", type=int, default=2048, help="MB per planner process (default 2048)")
    p.add_argument("--executor", choices=("process", "ray"), default="process")
    p.add_argument("--ray-address", help="address of a running Ray cluster (default: start a local one)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def run(args: argparse.Namespace) -> int:
    from gideon_cd.data.dataset import parse_split
    from gideon_cd.data.pipeline import PipelineOptions, parse_spec, run_pipeline

    if args.total is not None and args.total < 0 or args.add is not None and args.add < 0:
        raise GideonError("--total and --add must be >= 0")
    options = PipelineOptions(
        specs=[parse_spec(s) for s in args.specs],
        out=args.out,
        total=args.total,
        add=args.add,
        split=parse_split(args.split),
        planner=args.planner,
        workers=args.workers,
        seed=args.seed,
        time_limit=args.time_limit,
        memory_limit_mb=args.memory_limit,
        executor=args.executor,
        ray_address=args.ray_address,
        progress=not args.quiet,
    )
    manifest = run_pipeline(options)
    print(json.dumps({"splits": manifest["splits"], "counts": manifest["counts"]}, indent=2))
    return 0
