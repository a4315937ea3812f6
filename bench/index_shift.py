"""Does a model depend on the object indices it was trained on? Test problems with every index shifted.

Usage::

    python3 bench/index_shift.py --models gideon_cd/lm/default_model --dataset runs/mix/dataset \\
        --shifts 0,20 --out bench/results/index_shift

Each domain's first ``--n`` test problems are put into canonical names (as ``plan()`` puts
them for the model: ``b1 b2 ...``), then every object's index is raised by the shift
(``b21 b22 ...``) and the problem is planned in greedy state mode under those names (the model
is told to skip its own canonical renaming, which would undo the shift). The problem and the
plan are the same; only the indices differ. Problems larger than training are named exactly
so: ``b11`` to ``b30`` at 3x for a model trained on up to 10 blocks. Shift 0 is the baseline,
measured in the same run. Writes ``results.json`` and ``table.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
from pathlib import Path

from common import RESULTS, command_line, markdown_table, write_results


def shifted_problem(problem_text: str, shift: int) -> str:
    """``problem_text`` (in canonical names) with every indexed object name's index raised by ``shift``."""
    head, objects = problem_text.split("(:objects", 1)
    return head + "(:objects" + re.sub(r"\b([a-z_]+)(\d+)\b", lambda m: f"{m[1]}{int(m[2]) + shift}", objects)


def run(args: argparse.Namespace) -> list[dict]:
    from gideon_cd.lm.lite import load_lite_model
    from gideon_cd.lm.planning import plan
    from gideon_cd.pddl.matching import canonical_task, match_domain
    from gideon_cd.pddl.task import parse_task

    test = json.loads((args.dataset / "test.json").read_text())
    rows = []
    for model_dir in args.models:
        loaded = load_lite_model(model_dir)
        as_given = dataclasses.replace(loaded, extra={**loaded.extra, "canonical_names": False})
        for domain in args.domains:
            for shift in args.shifts:
                valid, lengths = 0, []
                records = [r for r in test if r["domain"] == domain][: args.n]
                for record in records:
                    task = parse_task(record["instruction"], record["input"])
                    canonical, _ = canonical_task(task, match_domain(task))
                    shifted = parse_task(canonical.domain_text, shifted_problem(canonical.problem_text, shift))
                    result = plan(shifted, model=as_given, mode="state", max_steps=args.max_steps)
                    valid += bool(result.report.valid)
                    lengths.append(len(result.actions))
                row = {"model": str(model_dir), "domain": domain, "shift": shift, "n": len(records), "valid": valid}
                row["median_length"] = sorted(lengths)[len(lengths) // 2]
                print(json.dumps(row), flush=True)
                rows.append(row)
    return rows


def table(rows: list[dict], command: str) -> str:
    cells = [(r["model"], r["domain"], r["shift"], f"{r['valid']}/{r['n']}", r["median_length"]) for r in rows]
    return f"`{command}`\n\n" + markdown_table(["model", "domain", "shift", "valid", "median length"], cells, (2, 3, 4))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", default="gideon_cd/lm/default_model", help="comma-separated model folders")
    p.add_argument("--dataset", type=Path, required=True)
    p.add_argument("--domains", default="blocksworld,ferry,gripper,logistics")
    p.add_argument("--shifts", default="0,20")
    p.add_argument("--n", type=int, default=10)
    p.add_argument("--max-steps", type=int, default=300)
    p.add_argument("--out", type=Path, default=RESULTS / "index_shift")
    args = p.parse_args(argv)
    args.models, args.domains = args.models.split(","), args.domains.split(",")
    args.shifts = [int(s) for s in args.shifts.split(",")]
    rows = run(args)
    command = command_line(argv)
    write_results(args.out, {"results.json": {"command": command, "rows": rows}, "table.md": table(rows, command)})
    print(table(rows, command))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
