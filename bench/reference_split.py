"""Write an Alpaca test split of the reference joint-bar problems (Teriyaki, solved by Probe).

The 100 NO-MACRO and 100 MACRO problems of ``shared/reference/joint-bar`` come
from the paper's own benchmark, not from our generator, so a model trained on
our data has never seen them. Each record carries the bundled domain's text as
the instruction, the problem as the input, Probe's plan (canonical text) as the
output, the domain name and a readable id. ``--per-domain N`` keeps the first N
problems of each domain. Usage:

    python bench/reference_split.py [--per-domain N] REFERENCE_DIR OUT.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from gideon_cd.plans import format_plan, parse_plan
from gideon_cd.resources import domain_path

FOLDERS = {
    "joint_bar": ("no-macro/problems", "no-macro/plans-val-format"),
    "joint_bar_25": ("macro/problems", "macro/plans"),
}


def build(reference: Path, per_domain: int | None = None) -> list[dict]:
    records = []
    for domain, (problems, plans) in FOLDERS.items():
        domain_text = domain_path(domain).read_text()
        for problem in sorted((reference / problems).glob("*.pddl"))[:per_domain]:
            plan = parse_plan(reference / plans / (problem.stem + ".plan"))
            records.append(
                {
                    "instruction": domain_text,
                    "input": problem.read_text(),
                    "output": format_plan(plan.actions),
                    "domain": domain,
                    "id": f"{domain}/{problem.stem}",
                }
            )
    return records


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description="Alpaca test split of the reference joint-bar problems")
    parser.add_argument("--per-domain", type=int, help="first N problems of each domain (default: all 100)")
    parser.add_argument("reference", type=Path, help="shared/reference/joint-bar")
    parser.add_argument("out", type=Path, help="the split to write (JSON)")
    args = parser.parse_args(argv)
    if not (args.reference / "macro" / "problems").is_dir():
        parser.error(f"{args.reference} is not the reference joint-bar folder")
    records = build(args.reference, args.per_domain)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(args.out.name + ".tmp")
    tmp.write_text(json.dumps(records, indent=1) + "\n")
    os.replace(tmp, args.out)
    print(f"{len(records)} records -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
