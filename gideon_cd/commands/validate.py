"""``gideon-cd validate``: check one plan, or a folder of plans against a folder of problems."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gideon_cd.errors import GideonError
from gideon_cd.resources import domain_file


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("validate", help="validate plans against a domain and problems")
    p.add_argument("domain", type=domain_file, help="domain file, or the name of a bundled domain (e.g. joint_bar)")
    p.add_argument("problem", type=Path, nargs="?", help="problem file (single-plan mode)")
    p.add_argument("plan", type=Path, nargs="?", help="plan file (single-plan mode)")
    p.add_argument("--problems", type=Path, help="folder of problems (batch mode)")
    p.add_argument("--plans", type=Path, help="folder of plans named like the problems (batch mode)")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    return p


def run(args: argparse.Namespace) -> int:
    from gideon_cd.pddl.validate import validate

    if args.problems or args.plans:
        if not (args.problems and args.plans) or args.problem or args.plan:
            raise GideonError("batch mode takes DOMAIN --problems DIR --plans DIR and nothing else")
        return _run_batch(args)
    if not (args.problem and args.plan):
        raise GideonError("give DOMAIN PROBLEM PLAN, or DOMAIN --problems DIR --plans DIR")
    report = validate(args.domain, args.problem, args.plan)
    if args.json:
        print(json.dumps(report.to_dict()))
    else:
        print(report.summary())
    return 0 if report.valid else 1


def _run_batch(args: argparse.Namespace) -> int:
    from gideon_cd.pddl.validate import validate

    for folder in (args.problems, args.plans):
        if not folder.is_dir():
            raise GideonError("not a folder", file=str(folder))
    counts = {True: 0, False: 0}
    for problem in sorted(args.problems.glob("*.pddl")):
        if problem.resolve() == args.domain.resolve():
            continue  # the domain may sit in the problems folder
        plan = args.plans / (problem.stem + ".plan")
        record: dict = {"problem": str(problem), "plan": str(plan)}
        try:
            report = validate(args.domain, problem, plan)
            record.update(report.to_dict())
            text = report.summary()
        except GideonError as exc:
            if exc.file == str(args.domain):
                raise
            record.update(valid=False, error=str(exc))
            text = f"invalid: {exc}"
        counts[record["valid"]] += 1
        print(json.dumps(record) if args.json else f"{problem.name}: {text}")
        sys.stdout.flush()
    print(f"{counts[True]} valid, {counts[False]} invalid")
    return 0 if counts[False] == 0 else 1
