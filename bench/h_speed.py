"""What the h_FF speed-ups of state mode's ranked line save, end to end: each against the code without it.

Usage (what produced bench/results/h_speed_trim/ and bench/results/h_speed_kept/)::

    python3 bench/h_speed.py --without trim --out bench/results/h_speed_trim
    python3 bench/h_speed.py --without kept --sets gripper:3:10,ferry:3:10,logistics:3:10,blocksworld:1:20 \
        --out bench/results/h_speed_kept

``--without trim``: :class:`~gideon_cd.planners.relaxed.RelaxedTask` with ``trim=False``, so
h_add reads every operator of the shared grounding, also those no state of the problem can
fire. ``--without kept``: no h_FF kept for a simulator's recent states
(:data:`gideon_cd.lm.prompts.EVALUATIONS_KEPT` 0), so each step evaluates its successors anew.

Each problem is planned twice in a row by the bundled model (lite runtime, greedy state
mode, helpful-action pruning as shipped), once as shipped and once without the speed-up,
alternating which goes first, so slow spells of a shared machine hit both; the grounding both
share is built first, untimed. ``domain:factor:n`` draws ``n`` problems at ``factor`` times
the training sizes (1: the training sizes) with the generator's ``--seed``, as
``bench/eval_domains.py`` does. Prints per set the median seconds per plan (wall and this
process's CPU), their ratio and how many plans came out identical (all must: neither speed-up
changes a value); writes ``rows.jsonl``, ``summary.json`` and ``summary.md``. With ``trim``,
gripper is a control: nothing is trimmed there.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import sys
import time
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # read when numpy loads: one BLAS thread

from gideon_cd.data.dpgc import scaled_sizes  # noqa: E402
from gideon_cd.data.generator import generate_problems  # noqa: E402
from gideon_cd.data.storage import atomic_write_text  # noqa: E402
from gideon_cd.lm import prompts  # noqa: E402
from gideon_cd.lm.lite import load_lite_model  # noqa: E402
from gideon_cd.lm.planning import plan  # noqa: E402
from gideon_cd.pddl.simulator import Simulator  # noqa: E402
from gideon_cd.pddl.task import parse_task  # noqa: E402
from gideon_cd.planners import relaxed  # noqa: E402
from gideon_cd.resources import domain_path, dpgc_dir  # noqa: E402

TRIMMED = relaxed.RelaxedTask
TIMES = ("wall_s", "cpu_s")
ARMS = ("shipped", "without")


class _Untrimmed(TRIMMED):
    def __init__(self, sim, conditional: str = "needed", trim: bool = False) -> None:
        super().__init__(sim, conditional, trim=False)


@contextlib.contextmanager
def _without(speed_up: str | None) -> Iterator[None]:
    """The code with ``speed_up`` (``trim``, ``kept``) turned off inside the block; as shipped for ``None``."""
    kept = prompts.EVALUATIONS_KEPT
    if speed_up == "trim":
        relaxed.RelaxedTask = _Untrimmed
    elif speed_up == "kept":
        prompts.EVALUATIONS_KEPT = 0
    try:
        yield
    finally:
        relaxed.RelaxedTask, prompts.EVALUATIONS_KEPT = TRIMMED, kept


def _problems(domain: str, factor: int, n: int, seed: int) -> list[str]:
    config = json.loads((dpgc_dir() / f"{domain}.json").read_text())
    sizes = scaled_sizes(config, factor) if factor > 1 else config
    return [g.text for g in generate_problems(domain_path(domain), sizes, n, seed=seed)]


def _run(loaded, domain_text: str, problem: str, max_steps: int, time_limit: float) -> dict:
    wall, cpu = time.perf_counter(), time.process_time()
    result = plan(parse_task(domain_text, problem), None, loaded, "state", max_steps=max_steps, time_limit=time_limit)
    return {
        "status": str(result.status),
        "length": len(result.actions),
        "plan": [str(action) for action in result.actions],
        "wall_s": round(time.perf_counter() - wall, 3),
        "cpu_s": round(time.process_time() - cpu, 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--without", choices=("trim", "kept"), required=True, help="the speed-up to compare against")
    parser.add_argument("--sets", default="logistics:1:20,logistics:2:10,logistics:3:10,gripper:3:5")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--max-steps", type=int, default=400)
    parser.add_argument("--time-limit", type=float, default=120.0)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    loaded = load_lite_model(None)
    rows: list[dict] = []
    for spec in args.sets.split(","):
        domain, factor, n = spec.split(":")
        domain_text = domain_path(domain).read_text()
        for k, problem in enumerate(_problems(domain, int(factor), int(n), args.seed)):
            relaxed.grounding_for(Simulator(parse_task(domain_text, problem)))  # shared by both arms: not timed
            order = ARMS if k % 2 == 0 else ARMS[::-1]
            for arm in order:
                with _without(args.without if arm == "without" else None):
                    got = _run(loaded, domain_text, problem, args.max_steps, args.time_limit)
                rows.append({"set": f"{domain} {factor}x", "problem": k, "arm": arm, **got})
                print(json.dumps({key: v for key, v in rows[-1].items() if key != "plan"}), flush=True)
    summary = _summarize(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "rows.jsonl", "".join(json.dumps(r) + "\n" for r in rows))
    atomic_write_text(args.out / "summary.json", json.dumps(summary, indent=1) + "\n")
    table = _table(summary, " ".join(["python3 bench/h_speed.py", *sys.argv[1:]]))
    atomic_write_text(args.out / "summary.md", table)
    print(table)


def _summarize(rows: list[dict]) -> list[dict]:
    out = []
    for name in dict.fromkeys(r["set"] for r in rows):
        arms = {arm: [r for r in rows if r["set"] == name and r["arm"] == arm] for arm in ARMS}
        pairs = list(zip(arms["shipped"], arms["without"]))
        med = {(arm, key): statistics.median(r[key] for r in got) for arm, got in arms.items() for key in TIMES}
        out.append({
            "set": name,
            "problems": len(pairs),
            "solved": {arm: sum(r["status"] == "solved" for r in got) for arm, got in arms.items()},
            "identical_plans": sum(a["plan"] == b["plan"] for a, b in pairs),
            "median_wall_s": {arm: med[arm, "wall_s"] for arm in arms},
            "median_cpu_s": {arm: med[arm, "cpu_s"] for arm in arms},
            "speedup_wall": round(med["without", "wall_s"] / med["shipped", "wall_s"], 2),
            "speedup_cpu": round(med["without", "cpu_s"] / med["shipped", "cpu_s"], 2),
        })  # fmt: skip
    return out


def _table(summary: list[dict], command: str) -> str:
    lines = [
        f"`{command}`",
        "",
        "| set | problems | solved (shipped / without) | identical plans | median s, shipped | median s, without"
        " | speed-up (wall) | speed-up (CPU) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for s in summary:
        lines.append(
            f"| {s['set']} | {s['problems']} | {s['solved']['shipped']} / {s['solved']['without']} | "
            f"{s['identical_plans']} | {s['median_wall_s']['shipped']:.2f} | {s['median_wall_s']['without']:.2f} | "
            f"{s['speedup_wall']:.2f}x | {s['speedup_cpu']:.2f}x |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
