"""What the bench scripts share: paths, the command a result records, timing, tables and writing results.

The scripts run as ``python3 bench/NAME.py`` against the installed package (``pip install -e .``): Python
puts a script's own folder first on ``sys.path``, so ``import common`` finds this module and nothing else
needs a path of its own.
"""

from __future__ import annotations

import datetime
import importlib.util
import json
import math
import os
import resource
import shlex
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

from gideon_cd.data.storage import atomic_write_json, atomic_write_text

ROOT = Path(__file__).resolve().parents[1]  # the checkout: bench/, tests/, runs/
RESULTS = ROOT / "bench" / "results"  # each script's default --out lies under it
REFERENCE = ROOT.parent / "shared" / "reference" / "joint-bar"  # the paper's joint-bar problems and plans


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command that reruns this script as it was run: ``python3 bench/NAME.py`` and ``argv`` (default: ours)."""
    script = Path(sys.argv[0]).resolve()
    name = script.relative_to(ROOT) if script.is_relative_to(ROOT) else script
    return shlex.join(["python3", str(name), *(sys.argv[1:] if argv is None else argv)])


def drawn_problems(domain: str, factor: float | None, n: int, seed: int) -> list:
    """``n`` problems of the bundled ``domain`` from its generator config at ``seed``; with ``factor``, every ranged
    pool fixed at ``factor`` x its largest count (:func:`~gideon_cd.data.dpgc.scaled_sizes`)."""
    from gideon_cd.data.dpgc import scaled_sizes
    from gideon_cd.data.generator import generate_problems
    from gideon_cd.resources import domain_path, dpgc_dir

    config = json.loads((dpgc_dir() / f"{domain}.json").read_text())
    sizes = config if factor is None else scaled_sizes(config, factor)
    return list(generate_problems(domain_path(domain), sizes, n, seed=seed))


def seen_keys(dataset: Path) -> set[str]:
    """The problem keys of a pipeline dataset's train and val splits (a record's ``id``, else computed): what a
    model trained on it has seen, so that a benchmark can leave those problems out."""
    from gideon_cd.data.generator import problem_key_from_text

    splits = [dataset / f"{split}.json" for split in ("train", "val")]
    if not any(path.is_file() for path in splits):
        raise SystemExit(f"error: {dataset} has no train.json or val.json")
    records = [r for path in splits if path.is_file() for r in json.loads(path.read_text(encoding="utf-8"))]
    return {r.get("id") or problem_key_from_text(r["instruction"], r["input"]) for r in records}


def commit() -> str:
    """The checkout's commit, with ``+changes`` when files the package is built from differ from it."""
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout
    dirty = subprocess.run(["git", "status", "--porcelain", "gideon_cd"], capture_output=True, text=True, cwd=ROOT)
    return head.strip() + ("+changes" if dirty.stdout.strip() else "")


def today() -> str:
    """The run's date (ISO), which every result records beside its commit."""
    return datetime.date.today().isoformat()


def cpu_seconds() -> float:
    """CPU seconds (user and system) of this process and of its children that have ended."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def percentile(values: Iterable[float], q: float) -> float | None:
    """The ``q``-th percentile (0-100) by nearest rank, or None without values."""
    ordered = sorted(values)
    if not ordered:
        return None
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q / 100 * len(ordered)) - 1))]


def run_timed(command: Sequence[str], env: dict[str, str] | None = None, log: Path | None = None) -> dict[str, Any]:
    """Run ``command`` in the checkout: seconds to its first stdout line and to its exit, CPU seconds, peak RSS.

    With ``log``, its output goes to that file and no first line is timed (``first_output_s`` None). CPU and
    memory come from the kernel (``wait4``), so they count the process alone; on a shared machine its wall
    time also counts the time it waited for a core.
    """
    start = time.perf_counter()
    first = None
    if log is None:
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, cwd=ROOT)
        if proc.stdout.readline():
            first = time.perf_counter() - start
        proc.stdout.read()
        _, status, usage = os.wait4(proc.pid, 0)
    else:
        with open(log, "w") as out:
            proc = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
            _, status, usage = os.wait4(proc.pid, 0)
    return {
        "first_output_s": first,
        "exit_s": time.perf_counter() - start,
        "cpu_s": usage.ru_utime + usage.ru_stime,
        "peak_rss_mb": usage.ru_maxrss / 1024,  # KiB on Linux
        "rc": os.waitstatus_to_exitcode(status),
    }


def map_logged(pool, function: Callable[[dict], dict], jobs: list[dict], log_path: Path, append: bool = False):
    """``pool.map(function, jobs)``'s rows, each written to ``log_path`` as a JSON line as it finishes.

    An interrupted run so keeps what it did; progress goes to stderr every 20 rows.
    """
    rows, started = [], time.perf_counter()
    with log_path.open("a" if append else "w") as log:
        for i, row in enumerate(pool.map(function, jobs, chunksize=1), 1):
            rows.append(row)
            log.write(json.dumps(row) + "\n")
            log.flush()
            if i % 20 == 0 or i == len(jobs):
                print(f"  {i}/{len(jobs)} plans, {time.perf_counter() - started:.0f} s", file=sys.stderr, flush=True)
    return rows


def ipc_scores(rows: list[dict]) -> dict:
    """Per (domain, set, solver), the IPC satisficing score summed over its problems (this run's best as reference):
    ``rows`` of ``domain``, ``set``, ``problem``, ``solver``, ``valid`` and ``length``."""
    best = {}
    for r in rows:
        if r["valid"]:
            key = (r["domain"], r["problem"])
            best[key] = min(best.get(key, r["length"]), r["length"])
    scores = defaultdict(float)
    for r in rows:
        score = 0.0
        if r["valid"]:  # a plan of no actions (the goal held already) is the best there is
            score = best[(r["domain"], r["problem"])] / r["length"] if r["length"] else 1.0
        scores[f"{r['domain']}/{r['set']}/{r['solver']}"] += score
    return {k: round(v, 2) for k, v in scores.items()}


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[object]], right: Sequence[int] = ()) -> str:
    """A markdown table of ``rows`` under ``header``; the columns numbered in ``right`` are right-aligned."""
    rule = ["---:" if i in right else "---" for i in range(len(header))]
    lines = [header, rule, *([str(cell) for cell in row] for row in rows)]
    return "".join("| " + " | ".join(line) + " |\n" for line in lines)


def text_table(rows: list[dict], label: tuple[str, int], columns: Sequence[tuple[str, str, int, str]]) -> str:
    """A fixed-width table: each row's ``run`` under ``label`` (title, width), then per column (key, title, width,
    format); a missing value prints as ``-``."""
    title, width = label
    lines = [f"{title:<{width}}" + "".join(f"{name:>{w}}" for _, name, w, _ in columns)]
    for row in rows:
        cells = (f"{'-':>{w}}" if row[key] is None else f"{row[key]:>{w}{fmt}}" for key, _, w, fmt in columns)
        lines.append(f"{row['run']:<{width}}" + "".join(cells))
    return "\n".join(lines)


def write_results(out: Path, files: dict[str, Any]) -> None:
    """Each of ``files`` (name -> text, or a value to write as JSON) into the folder ``out``, atomically."""
    for name, value in files.items():
        if isinstance(value, str):
            atomic_write_text(out / name, value)
        else:
            atomic_write_json(out / name, value)


def tiny_models() -> ModuleType:
    """The tests' builders of small random-weight models (``tests/helpers/tiny_models.py``), loaded from its file."""
    path = ROOT / "tests" / "helpers" / "tiny_models.py"
    spec = importlib.util.spec_from_file_location("tiny_models", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
