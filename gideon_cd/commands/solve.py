"""``gideon-cd solve``: run a classical planner over a folder of problems, writing validated ``.plan`` files."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gideon_cd.errors import GideonError


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("solve", help="solve a folder of problems with a classical planner (validated plans)")
    p.add_argument("domain", help="domain file, or the name of a bundled domain (e.g. joint_bar)")
    p.add_argument("--problems", type=Path, required=True, help="folder of .pddl problems")
    p.add_argument("--out", type=Path, required=True, help="folder for <stem>.plan files")
    p.add_argument("--planner", default="fast-downward", help="planner name (default fast-downward)")
    p.add_argument("--time-limit", type=float, default=60.0, help="seconds per problem (default 60)")
    p.add_argument("--memory-limit", type=int, default=2048, help="MB per planner process (default 2048)")
    p.add_argument("--workers", type=int, default=0, help="parallel planner processes (default: all cores)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def run(args: argparse.Namespace) -> int:
    from gideon_cd.data.solve import solve_folder
    from gideon_cd.resources import domain_file

    args.domain = domain_file(args.domain)
    if not args.problems.is_dir():
        raise GideonError("not a folder", file=str(args.problems))
    if not args.domain.is_file():
        raise GideonError("domain file not found", file=str(args.domain))
    counts = solve_folder(
        args.domain,
        args.problems,
        args.out,
        planner=args.planner,
        time_limit=args.time_limit,
        memory_limit_mb=args.memory_limit,
        workers=args.workers,
        progress=not args.quiet,
    )
    print(json.dumps(counts))
    return 0 if counts.get("failed", 0) == 0 else 1
