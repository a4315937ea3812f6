"""``gideon-cd learn``: learn a domain from example problems into a model folder every planner entry point takes."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from gideon_cd.errors import GideonError

DESCRIPTION = (
    "Solve the example problems with the package's planners, draw more problems of their kind by random walks "
    "from their initial states, solve and validate them, and train a small model from scratch on them within "
    "the budget. The folder OUT is then a model for gideon-cd plan --model OUT. Interrupted or out of budget, "
    "rerun the same command: it continues from its journal."
)


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("learn", help="learn a domain from example problems (a model folder)", description=DESCRIPTION)
    p.add_argument("domain", type=Path, help="domain file")
    p.add_argument("examples", type=Path, nargs="+", help="example problem files, or folders of them")
    p.add_argument("--out", type=Path, required=True, help="the model folder to write (and to resume)")
    p.add_argument("--budget", type=float, default=60.0, help="minutes of wall clock for this run (default 60)")
    p.add_argument("--problems", type=int, default=400, help="solved problems to draw (default 400)")
    p.add_argument("--time-limit", type=float, default=10.0, help="seconds per example and planner (default 10)")
    p.add_argument("--problem-time-limit", type=float, default=5.0, help="seconds per drawn problem (default 5)")
    p.add_argument("--base", default="small", help="from-scratch model size: tiny, small, medium (default small)")
    p.add_argument("--max-steps", type=int, help="at most this many training steps, whatever the budget allows")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--planners", default="builtin,fast-downward", help="planners tried in turn (default %(default)s)")
    p.add_argument("--threads", type=int, default=1, help="torch threads while training (default 1)")
    p.add_argument("--evaluate", type=int, default=10, help="held-out problems planned at the end (default 10)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return p


def run(args: argparse.Namespace) -> int:
    from gideon_cd.learning import LearnOptions, learn
    from gideon_cd.lm.sizes import is_scratch_size

    if args.budget <= 0:
        raise GideonError(f"--budget must be a positive number of minutes, not {args.budget:g}")
    if not is_scratch_size(args.base):
        raise GideonError(f"--base must be a from-scratch size (tiny, small, medium, large, deep), not {args.base!r}")
    options = LearnOptions(
        domain=args.domain,
        examples=list(args.examples),
        out=args.out,
        budget_minutes=args.budget,
        problems=args.problems,
        time_limit=args.time_limit,
        problem_time_limit=args.problem_time_limit,
        base=args.base,
        max_steps=args.max_steps,
        seed=args.seed,
        planners=tuple(name.strip() for name in args.planners.split(",") if name.strip()),
        threads=args.threads,
        evaluate=args.evaluate,
        command=command_line(args),
        progress=(lambda message: None) if args.quiet else _progress,
    )
    report = learn(options)
    if not report.complete:
        print(
            f"stopped in the {report.stopped_in} stage (budget spent); rerun the same command to continue",
            file=sys.stderr,
        )
        return 1
    evaluation = report.evaluation
    print(
        f"learned {args.out}: {report.examples_solved}/{report.examples} examples solved, {report.problems_solved} "
        f"problems drawn and solved, {report.training_steps} training steps; held-out: "
        f"{evaluation.get('solved', 0)}/{evaluation.get('planned', 0)} solved"
    )
    return 0


def command_line(args: argparse.Namespace) -> str:
    """The command as one line that reruns it (for the model card)."""
    words = ["gideon-cd", "learn", str(args.domain), *map(str, args.examples), "--out", str(args.out)]
    words += [
        "--budget",
        f"{args.budget:g}",
        "--problems",
        str(args.problems),
        "--base",
        args.base,
        "--seed",
        str(args.seed),
    ]
    if args.max_steps is not None:
        words += ["--max-steps", str(args.max_steps)]
    return shlex.join(words)


def _progress(message: str) -> None:
    print(f"[learn] {message}", file=sys.stderr, flush=True)
