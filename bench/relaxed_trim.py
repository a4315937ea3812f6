"""What trimming the relaxation to the operators a problem can fire saves, end to end.

Usage (what produced bench/results/relaxed_trim/)::

    python3 bench/relaxed_trim.py --sets logistics:1:20,logistics:2:10,logistics:3:10,gripper:3:5

Each problem is planned twice in a row by the bundled model (lite runtime, greedy state
mode, helpful-action pruning as shipped), once with :class:`~gideon_cd.planners.relaxed.RelaxedTask`
trimmed (the default) and once with ``trim=False``, alternating which goes first, so
slow spells of a shared machine hit both; the grounding both share is built first, untimed.
``domain:factor:n`` draws ``n`` problems at ``factor`` times the training sizes (1: the
training sizes) with the generator's ``--seed``, as ``bench/eval_domains.py`` does. Prints
per set the median seconds per plan (wall and this process's CPU), their ratio and how many
plans came out identical (all must: trimming changes no value); writes ``rows.jsonl``,
``summary.json`` and ``summary.md``. gripper is a control: nothing is trimmed there.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # read when numpy loads: one BLAS thread

from gideon_cd.data.dpgc import scaled_sizes  # noqa: E402
from gideon_cd.data.generator import generate_problems  # noqa: E402
from gideon_cd.data.storage import atomic_write_text  # noqa: E402
from gideon_cd.lm.lite import load_lite_model  # noqa: E402
from gideon_cd.lm.planning import plan  # noqa: E402
from gideon_cd.pddl.simulator import Simulator  # noqa: E402
from gideon_cd.pddl.task import parse_task  # noqa: E402
from gideon_cd.planners import relaxed  # noqa: E402
from gideon_cd.resources import domain_path, dpgc_dir  # noqa: E402

TRIMMED = relaxed.RelaxedTask
TIMES = ("wall_s", "cpu_s")


class _Untrimmed(TRIMMED):
    def __init__(self, sim, conditional: str = "needed", trim: bool = False) -> None:
        super().__init__(sim, conditional, trim=False)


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
    parser.add_argument("--sets", default="logistics:1:20,logistics:2:10,logistics:3:10,gripper:3:5")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--max-steps", type=int, default=400)
    parser.add_argument("--time-limit", type=float, default=120.0)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "relaxed_trim")
    args = parser.parse_args()
    loaded = load_lite_model(None)
    rows: list[dict] = []
    for spec in args.sets.split(","):
        domain, factor, n = spec.split(":")
        domain_text = domain_path(domain).read_text()
        for k, problem in enumerate(_problems(domain, int(factor), int(n), args.seed)):
            relaxed.grounding_for(Simulator(parse_task(domain_text, problem)))  # shared by both arms: not timed
            order = ("trimmed", "untrimmed") if k % 2 == 0 else ("untrimmed", "trimmed")
            for arm in order:
                relaxed.RelaxedTask = TRIMMED if arm == "trimmed" else _Untrimmed
                try:
                    got = _run(loaded, domain_text, problem, args.max_steps, args.time_limit)
                finally:
                    relaxed.RelaxedTask = TRIMMED
                rows.append({"set": f"{domain} {factor}x", "problem": k, "arm": arm, **got})
                print(json.dumps({key: v for key, v in rows[-1].items() if key != "plan"}), flush=True)
    summary = _summarize(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "rows.jsonl", "".join(json.dumps(r) + "\n" for r in rows))
    atomic_write_text(args.out / "summary.json", json.dumps(summary, indent=1) + "\n")
    table = _table(summary, " ".join(["python3 bench/relaxed_trim.py", *sys.argv[1:]]))
    atomic_write_text(args.out / "summary.md", table)
    print(table)


def _summarize(rows: list[dict]) -> list[dict]:
    out = []
    for name in dict.fromkeys(r["set"] for r in rows):
        arms = {arm: [r for r in rows if r["set"] == name and r["arm"] == arm] for arm in ("trimmed", "untrimmed")}
        pairs = list(zip(arms["trimmed"], arms["untrimmed"]))
        med = {(arm, key): statistics.median(r[key] for r in got) for arm, got in arms.items() for key in TIMES}
        out.append({
            "set": name,
            "problems": len(pairs),
            "solved": {arm: sum(r["status"] == "solved" for r in got) for arm, got in arms.items()},
            "identical_plans": sum(a["plan"] == b["plan"] for a, b in pairs),
            "median_wall_s": {arm: med[arm, "wall_s"] for arm in arms},
            "median_cpu_s": {arm: med[arm, "cpu_s"] for arm in arms},
            "speedup_wall": round(med["untrimmed", "wall_s"] / med["trimmed", "wall_s"], 2),
            "speedup_cpu": round(med["untrimmed", "cpu_s"] / med["trimmed", "cpu_s"], 2),
        })  # fmt: skip
    return out


def _table(summary: list[dict], command: str) -> str:
    lines = [
        f"`{command}`",
        "",
        "| set | problems | solved (trimmed / not) | identical plans | median s, trimmed | median s, untrimmed"
        " | speed-up (wall) | speed-up (CPU) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for s in summary:
        lines.append(
            f"| {s['set']} | {s['problems']} | {s['solved']['trimmed']} / {s['solved']['untrimmed']} | "
            f"{s['identical_plans']} | {s['median_wall_s']['trimmed']:.2f} | {s['median_wall_s']['untrimmed']:.2f} | "
            f"{s['speedup_wall']:.2f}x | {s['speedup_cpu']:.2f}x |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
