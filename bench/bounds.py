"""Work bounded by the request (issue #36): a 1,000-block blocksworld planned with ``time_limit=5``, twice.

Building the prompt of such a problem once ground every action (2,002,000 of them) with no
check of the time limit: minutes past it, and gigabytes kept by the grounding cache. Each row
here plans the problem twice in this one process with the default ``plan()``:

- ``refused``: the default grounding limit (``max_grounding``) refuses it before grounding;
- ``timeout``: with the limit raised past the problem's size, grounding runs under the plan's
  budget and stops at its time limit;

and ``baseline``: a 10-block problem, planned twice the same way; its second call (the model
loaded) is the unit of the ``x 10-block plan`` column. Per call: the status (or the error's
class), seconds, and the growth of the process's resident memory (RSS, psutil) since before
the first call of the row.

    python3 bench/bounds.py [--blocks 1000] [--time-limit 5] [--out bench/results/bounds]

Targets: each call answers within 10 s, and RSS grows less than 1 GB over the two calls.
"""

from __future__ import annotations

import argparse
import random
import time
from pathlib import Path

import common
import psutil

from gideon_cd import plan
from gideon_cd.errors import GideonError
from gideon_cd.resources import domain_path

TARGET_S = 10.0
TARGET_RSS_MB = 1000.0


def blocks_problem(n: int, seed: int) -> str:
    """A blocksworld problem of ``n`` blocks: random towers to restack as other random towers."""
    rng = random.Random(seed)
    names = [f"b{i}" for i in range(n)]

    def towers() -> list[list[str]]:
        order = rng.sample(names, n)
        cuts = sorted(rng.sample(range(1, n), max(1, n // 10) - 1)) if n > 1 else []
        return [order[a:b] for a, b in zip([0, *cuts], [*cuts, n])]

    start, goal = towers(), towers()
    init = ["(handempty)"]
    for tower in start:
        init += [f"(ontable {tower[0]})", f"(clear {tower[-1]})"]
        init += [f"(on {above} {below})" for below, above in zip(tower, tower[1:])]
    goals = [f"(on {above} {below})" for tower in goal for below, above in zip(tower, tower[1:])]
    return (
        f"(define (problem blocks-{n}) (:domain blocksworld)\n (:objects {' '.join(names)})\n"
        f" (:init {' '.join(init)})\n (:goal (and {' '.join(goals)})))\n"
    )


def run_row(name: str, problem: Path, time_limit: float, max_grounding: int | None) -> list[dict]:
    """Two plans of ``problem`` in this process: status, seconds and RSS growth after each."""
    process = psutil.Process()
    before = process.memory_info().rss
    calls = []
    for call in (1, 2):
        start = time.monotonic()
        try:
            kwargs = {} if max_grounding is None else {"max_grounding": max_grounding}
            outcome = str(plan(domain_path("blocksworld"), problem, time_limit=time_limit, **kwargs).status)
        except GideonError as exc:
            outcome = type(exc).__name__
        seconds = time.monotonic() - start
        growth = (process.memory_info().rss - before) / 1e6
        calls.append({"row": name, "call": call, "outcome": outcome, "seconds": seconds, "rss_growth_mb": growth})
    return calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--blocks", type=int, default=1000)
    parser.add_argument("--time-limit", type=float, default=5.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=common.RESULTS / "bounds")
    args = parser.parse_args()

    folder = common.ROOT / "runs" / "bounds"
    folder.mkdir(parents=True, exist_ok=True)
    large, small = folder / f"blocks-{args.blocks}.pddl", folder / "blocks-10.pddl"
    large.write_text(blocks_problem(args.blocks, args.seed))
    small.write_text(blocks_problem(10, args.seed))
    raised = 3 * args.blocks * args.blocks  # past the problem's 2n^2 + 2n ground actions
    rows = [
        *run_row("baseline (10 blocks)", small, args.time_limit, None),
        *run_row(f"refused ({args.blocks} blocks)", large, args.time_limit, None),
        *run_row(f"timeout ({args.blocks} blocks, max_grounding={raised:,})", large, args.time_limit, raised),
    ]
    baseline = rows[1]["seconds"]  # the 10-block plan's second call: the model loaded, nothing large
    for r in rows:
        r["x_baseline"] = r["seconds"] / baseline
        r["within_target"] = r["seconds"] < TARGET_S and r["rss_growth_mb"] < TARGET_RSS_MB
    table = common.markdown_table(
        ["row", "call", "outcome", "seconds", "x 10-block plan", "RSS growth (MB)", "within target"],
        [
            [r["row"], r["call"], r["outcome"], f"{r['seconds']:.2f}", f"{r['x_baseline']:.1f}",
             f"{r['rss_growth_mb']:.0f}", "yes" if r["within_target"] else "NO"]
            for r in rows
        ],
        right=(1, 3, 4, 5),
    )  # fmt: skip
    summary = (
        f"# Work bounded by the request: {args.blocks}-block blocksworld, time_limit={args.time_limit:g}\n\n"
        f"`{common.command_line()}` (one process; targets: under {TARGET_S:g} s a call, RSS growth under "
        f"{TARGET_RSS_MB:g} MB over two calls).\n\n{table}\n"
    )
    print(summary)
    results = {"command": common.command_line(), "baseline_s": baseline, "rows": rows}
    common.write_results(args.out, {"results.json": results, "table.md": summary})


if __name__ == "__main__":
    main()
