"""What keeping each plan's cache between its steps saves: plan_many on the lite runtime, with and without it.

Usage (what produced bench/results/plan_many/lite_rows/ab.json)::

    python3 bench/lite_rows_ab.py --problems 200 --batch-size 64 --repeats 3

The two settings alternate ``--repeats`` times on the same joint-bar problems (those
of ``bench/plan_many.py``), so slow spells of a shared machine hit both; each run's
plans per CPU second of this process, their medians and the ratio are printed and
written to ``--out``. Without the kept cache every step prompt is read whole.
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

from bench.plan_many import joint_bar_tasks  # noqa: E402
from gideon_cd.lm import lite  # noqa: E402
from gideon_cd.lm.batch import plan_many  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", type=int, default=200)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "plan_many" / "lite_rows" / "ab.json")
    args = parser.parse_args()
    loaded = lite.load_lite_model(None)
    tasks = joint_bar_tasks(args.problems, args.seed)
    kept = lite._shared_prefix
    runs: dict[str, list[float]] = {"cache kept": [], "no cache kept": []}
    for _ in range(args.repeats):
        for label in runs:
            lite._shared_prefix = kept if label == "cache kept" else (lambda held, prompt: 0)
            cpu = time.process_time()
            results = plan_many(tasks, loaded, "state", batch_size=args.batch_size)
            runs[label].append(round(len(tasks) / (time.process_time() - cpu), 3))
            assert all(r.report.valid for r in results)
            print(label, runs[label][-1], "plans per CPU s", flush=True)
    medians = {label: statistics.median(values) for label, values in runs.items()}
    summary = {
        "command": " ".join(["python3", "bench/lite_rows_ab.py", *sys.argv[1:]]),
        "problems": len(tasks),
        "batch_size": args.batch_size,
        "plans_per_cpu_s": runs,
        "median": medians,
        "ratio_kept_to_not": round(medians["cache kept"] / medians["no cache kept"], 3),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary["median"]), "ratio", summary["ratio_kept_to_not"])


if __name__ == "__main__":
    main()
