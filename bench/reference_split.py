"""Write an Alpaca test split of the reference joint-bar problems (Teriyaki, solved by Probe).

The 100 NO-MACRO and 100 MACRO problems of ``shared/reference/joint-bar`` come
from the paper's own benchmark, not from our generator, so a model trained on
our data has never seen them. Each record carries the bundled domain's text as
the instruction, the problem as the input, Probe's plan (canonical text) as the
output, the domain name and a readable id. ``--per-domain N`` keeps the first N
problems of each domain; ``--exclude-seen DATASET_DIR`` leaves out (and counts)
every problem whose key (:func:`gideon_cd.data.generator.problem_key`) occurs in that
dataset's train or val split, so the model is only scored on problems it never saw.
Usage:

    python bench/reference_split.py [--per-domain N] [--exclude-seen DIR/dataset] REFERENCE_DIR OUT.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from common import seen_keys

from gideon_cd.data.generator import problem_key
from gideon_cd.data.storage import atomic_write_text
from gideon_cd.pddl.plan_text import format_plan, read_plan
from gideon_cd.pddl.task import parse_task
from gideon_cd.resources import domain_path

FOLDERS = {
    "joint_bar": ("no-macro/problems", "no-macro/plans-val-format"),
    "joint_bar_25": ("macro/problems", "macro/plans"),
}


def build(reference: Path, per_domain: int | None = None, exclude: set[str] = frozenset()) -> tuple[list[dict], int]:
    """The records, and how many problems were left out as seen in training."""
    records, excluded = [], 0
    for domain, (problems, plans) in FOLDERS.items():
        domain_text = domain_path(domain).read_text()
        kept = 0
        for problem in sorted((reference / problems).glob("*.pddl")):
            if per_domain is not None and kept >= per_domain:
                break
            if exclude and problem_key(parse_task(domain_text, problem.read_text())) in exclude:
                excluded += 1
                continue
            kept += 1
            plan = read_plan(reference / plans / (problem.stem + ".plan"))
            records.append(
                {
                    "instruction": domain_text,
                    "input": problem.read_text(),
                    "output": format_plan(plan.actions),
                    "domain": domain,
                    "id": f"{domain}/{problem.stem}",
                }
            )
    return records, excluded


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description="Alpaca test split of the reference joint-bar problems")
    parser.add_argument("--per-domain", type=int, help="first N problems of each domain (default: all 100)")
    parser.add_argument("--exclude-seen", type=Path, metavar="DATASET_DIR", help="a model's DIR/dataset")
    parser.add_argument("reference", type=Path, help="shared/reference/joint-bar")
    parser.add_argument("out", type=Path, help="the split to write (JSON)")
    args = parser.parse_args(argv)
    if not (args.reference / "macro" / "problems").is_dir():
        parser.error(f"{args.reference} is not the reference joint-bar folder")
    exclude = seen_keys(args.exclude_seen) if args.exclude_seen else set()
    records, excluded = build(args.reference, args.per_domain, exclude)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(records, indent=1) + "\n")
    note = f" ({excluded} left out: seen in {args.exclude_seen})" if args.exclude_seen else ""
    print(f"{len(records)} records -> {args.out}{note}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
