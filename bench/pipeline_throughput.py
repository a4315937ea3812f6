"""Pipeline throughput: solved-and-validated joint_bar problems per second, per planner, 2 workers.

Usage (what produced bench/results/pipeline_throughput/)::

    python3 bench/pipeline_throughput.py --out bench/results/pipeline_throughput

Every available planner builds the same dataset (``joint_bar``, same seed, so the
same generated problems) through :func:`gideon_cd.data.pipeline.run_pipeline` with 2
workers, in one run, side by side. Reported per planner: solved problems per
second of the solve stage (wall clock; every plan is replayed by our validator
inside the workers), CPU seconds per solved problem (the pipeline and its
workers; robust to other load on the machine), failures, and mean plan length on
the problems that every planner solved, as a ratio to Fast Downward's. Then the
pipeline's own peak RSS as ``--total`` grows (builtin planner, fresh process per
size): records are streamed to disk, so it should stay flat.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import RESULTS, ROOT, command_line, cpu_seconds, write_results

from gideon_cd.data.pipeline import PipelineOptions, parse_spec, run_pipeline
from gideon_cd.planners import available_planners

DEFAULT_TOTALS = {"builtin": 60, "fast-downward": 12, "lapkt": 8, "probe": 12}


def measure_planner(planner: str, total: int, workers: int, folder: Path) -> dict:
    out = folder / planner
    cpu0 = cpu_seconds()
    start = time.perf_counter()
    manifest = run_pipeline(
        PipelineOptions(
            specs=[parse_spec("joint_bar")],
            out=out,
            total=total,
            planner=planner,
            workers=workers,
            seed=0,
            time_limit=120.0,
            progress=False,
        )
    )
    wall = time.perf_counter() - start
    cpu = cpu_seconds() - cpu0
    run = manifest["runs"][-1]
    counts = manifest["counts"]["joint_bar"]
    lengths = {}
    for line in (out / "logs" / "journal.jsonl").read_text().splitlines():
        entry = json.loads(line)
        if entry["status"] == "solved":
            lengths[entry["key"]] = entry["length"]
    return {
        "planner": planner,
        "total": total,
        "workers": workers,
        "solved": counts["solved"],
        "attempted": counts["attempted"],
        "failures": counts["failures"],
        "solve_wall_s": run["solve_wall_s"],
        "pipeline_wall_s": round(wall, 3),
        "solved_per_s": round(counts["solved"] / run["solve_wall_s"], 3),
        "cpu_s_per_solved": round(cpu / max(1, counts["solved"]), 3),
        "lengths": lengths,
    }


_RSS_CHILD = """
import json, resource, sys
from pathlib import Path
from gideon_cd.data.pipeline import PipelineOptions, parse_spec, run_pipeline
run_pipeline(PipelineOptions(specs=[parse_spec("joint_bar")], out=Path(sys.argv[1]), total=int(sys.argv[2]),
             planner="builtin", workers=2, progress=False))
print(json.dumps({"main_max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "worker_max_rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))
"""


def measure_rss(total: int, folder: Path) -> dict:
    out = folder / f"rss-{total}"
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", _RSS_CHILD, str(out), str(total)], capture_output=True, text=True, cwd=ROOT, check=True
    )
    result = json.loads(done.stdout.strip().splitlines()[-1])
    return {"total": total, "wall_s": round(time.perf_counter() - start, 2), **result}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=RESULTS / "pipeline_throughput")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--planners", nargs="*", help="default: every available planner")
    parser.add_argument("--total", type=int, help="problems per planner (default: per-planner sizes)")
    parser.add_argument("--rss-totals", type=int, nargs="*", default=[25, 100, 400])
    args = parser.parse_args(argv)
    planners = args.planners or [p for p in available_planners() if p != "random"]  # a policy, not a planner
    rows = []
    with tempfile.TemporaryDirectory(prefix="gideon-bench-") as tmp:
        folder = Path(tmp)
        for planner in planners:
            total = args.total or DEFAULT_TOTALS.get(planner, 12)
            print(f"{planner}: {total} problems ...", flush=True)
            rows.append(measure_planner(planner, total, args.workers, folder))
        common = set.intersection(*(set(r["lengths"]) for r in rows)) if rows else set()
        fd = next((r for r in rows if r["planner"] == "fast-downward"), None)
        for r in rows:
            r["common_problems"] = len(common)
            r["mean_length_common"] = round(sum(r["lengths"][k] for k in common) / len(common), 3) if common else None
            r["mean_length_all"] = round(sum(r["lengths"].values()) / max(1, len(r["lengths"])), 3)
        for r in rows:
            if fd:  # against Fast Downward on the problems both solved
                both = set(r["lengths"]) & set(fd["lengths"])
                if both:
                    ratio = sum(r["lengths"][k] for k in both) / sum(fd["lengths"][k] for k in both)
                    r["length_vs_fd_pairwise"] = round(ratio, 3)
                    r["pairwise_problems"] = len(both)
            if fd and fd["mean_length_common"] and r["mean_length_common"]:
                r["length_vs_fd"] = round(r["mean_length_common"] / fd["mean_length_common"], 3)
                r["throughput_vs_fd"] = round(r["solved_per_s"] / fd["solved_per_s"], 2)
        rss = []
        for total in args.rss_totals:
            print(f"rss: --total {total} ...", flush=True)
            rss.append(measure_rss(total, folder))
    header = (
        f"{'planner':<14}{'solved':>8}{'solved/s':>10}{'CPU s/solved':>14}{'mean len*':>11}{'len/FD*':>8}"
        f"{'len/FD**':>9}{'x FD':>7}"
    )
    table = [header]
    for r in rows:
        table.append(
            f"{r['planner']:<14}{r['solved']:>5}/{r['attempted']:<3}{r['solved_per_s']:>9.2f}"
            f"{r['cpu_s_per_solved']:>14.2f}{r['mean_length_common'] or 0:>11.2f}"
            f"{r.get('length_vs_fd', float('nan')):>8.3f}{r.get('length_vs_fd_pairwise', float('nan')):>9.3f}"
            f"{r.get('throughput_vs_fd', float('nan')):>7.1f}"
        )
    table.append(f"* mean plan length on the {len(common)} problems every planner solved")
    table.append("** total plan length over the problems this planner and Fast Downward both solved, as a ratio")
    table.append(f"\n{'--total':>8}{'main RSS MB':>13}{'worker RSS MB':>15}{'wall s':>8}")
    for r in rss:
        table.append(f"{r['total']:>8}{r['main_max_rss_mb']:>13.1f}{r['worker_max_rss_mb']:>15.1f}{r['wall_s']:>8.1f}")
    print("\n" + "\n".join(table))
    summary = {
        "command": command_line(argv),
        "machine": {"cpus": os.cpu_count(), "load_avg_at_end": os.getloadavg()},
        "planners": [{k: v for k, v in r.items() if k != "lengths"} for r in rows],
        "rss": rss,
    }
    text = f"# {summary['command']}\n# load average at the end: {os.getloadavg()}\n" + "\n".join(table) + "\n"
    write_results(args.out, {"summary.json": summary, "table.txt": text})
    print(f"\nwrote {args.out / 'summary.json'} and table.txt")
    return 0


if __name__ == "__main__":
    sys.exit(main())
