"""Problem-generator throughput: problems per second for each bundled DPGC config.

The baseline, measured in the same run, is parsing each generated problem
with the package's loader (what computing the key or the trivial-goal check from the
loaded task would cost): the generator keys problems from its own sets, so the
ratio shows how much that saves. Prints a table and writes
``bench/results/generator_throughput.json`` (``--out``).

    python3 bench/generator_throughput.py [-n 2000] [--out FILE]
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

from common import RESULTS, command_line, write_results

from gideon_cd.data.generator import generate_problems
from gideon_cd.pddl.source import Source
from gideon_cd.pddl.task import task_from_sources
from gideon_cd.resources import bundled_domains, domain_path, dpgc_dir


def measure(name: str, n: int, seed: int) -> dict:
    domain, config = domain_path(name), dpgc_dir() / f"{name}.json"
    list(generate_problems(domain, config, 5, seed=seed + 1))  # warm imports and caches
    start = time.perf_counter()
    problems = list(generate_problems(domain, config, n, seed=seed))
    generate_s = time.perf_counter() - start
    sample = problems[: min(n, 200)]
    start = time.perf_counter()
    for p in sample:
        task_from_sources(Source.from_file(domain, "domain"), Source.from_text(p.text, "problem"))  # file + text
    load_s = (time.perf_counter() - start) / len(sample)
    rate = n / generate_s
    return {
        "config": name,
        "problems": n,
        "generate_per_s": round(rate, 1),
        "load_task_per_s": round(1 / load_s, 1),
        "ratio": round(rate * load_s, 1),
        "distinct": len({p.key for p in problems}),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-n", type=int, default=2000, help="problems per config (default 2000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS / "generator_throughput.json", help="the JSON to write")
    args = parser.parse_args()
    names = [d for d in bundled_domains() if (dpgc_dir() / f"{d}.json").exists()]
    rows = [measure(name, args.n, args.seed) for name in names]
    print(f"{'config':<14}{'problems':>10}{'generated/s':>14}{'load_task/s':>14}{'ratio':>8}")
    for r in rows:
        print(
            f"{r['config']:<14}{r['problems']:>10}{r['generate_per_s']:>14,.0f}"
            f"{r['load_task_per_s']:>14,.1f}{r['ratio']:>7.0f}x"
        )
    record = {"command": command_line(), "machine": platform.platform(), "python": platform.python_version()}
    write_results(args.out.parent, {args.out.name: {**record, "rows": rows}})
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
