"""The symbolic core's speed (issue #37): grounding, h_FF, state mode's per-step work and the h_FF search.

Usage::

    python3 bench/core_speed.py --baseline COMMIT [--domains blocksworld ferry] [--sizes 1 5 10]

Each measurement runs twice, in fresh processes of its own, one after the other: once with the package
at ``--baseline`` (a git worktree of that commit, made in a temporary folder for this run and removed
after it; only that child gets it on ``PYTHONPATH``) and once with the checkout's package, so every
ratio compares two figures of the same run on the same problems. Problems are drawn from the bundled
DPGC configs at ``--sizes`` times their largest training size (``common.drawn_problems``, fresh seeds
of our own), one a cell. Each child is pinned to one core. Parts (``--parts``):

- ``ground``: the relaxed grounding (``grounding.Grounding``, from the seed grounding uses) at
  ``--ground-sizes``, no size limit: seconds, atoms, ground actions;
- ``eval``: h_FF (``RelaxedTask.evaluate``) on the ``--states`` states of a seeded random walk,
  after the relaxed task is built: evaluations a second; ``same``: the values and helpful actions
  agree between the two versions;
- ``step``: state mode's per-step symbolic work with the helpful line, as a plan loop does it
  (successors for loop avoidance, ``helpful.ranked_helpful``: h_FF of the state and of each helpful
  successor, ``helpful_set``, ``allowed_actions``), along ``--steps`` steps that each take the lowest
  allowed change in h_FF: ms a step (median; the first step, which builds the relaxed task, apart);
  ``same``: the same actions taken;
- ``search``: the ``builtin`` planner as ``bench/scale.py``'s ``ff-greedy`` runs it (pure greedy
  lazy best-first on h_FF with preferred operators), ``--time-limit`` seconds: status, seconds,
  expansions, evaluations a second, plan length; ``same``: the same plan.

Writes ``--out``: ``rows.jsonl`` (one line a child), ``summary.md`` and ``summary.json``; prints the table.
The machine is shared: the 1-minute load average is kept with each row and summarised.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import RESULTS, ROOT, command_line, drawn_problems, markdown_table, write_results

PARTS = ("ground", "eval", "step", "search")
CHILD_GRACE_S = 120.0  # past a child's own limits before it is killed


def digest(value: object) -> str:
    """A short fingerprint of a JSON-able value, to tell whether two versions computed the same."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()[:12]


# --- the child: one measurement, with whichever package PYTHONPATH gives it ------------------------------


def _task(job: dict):
    from gideon_cd.pddl.budget import Budget
    from gideon_cd.pddl.simulator import Simulator
    from gideon_cd.pddl.task import parse_task
    from gideon_cd.resources import domain_path

    task = parse_task(domain_path(job["domain"]).read_text(), job["problem_text"], cache=False)
    return Simulator(task, budget=Budget(max_grounding=None))


def child_ground(job: dict) -> dict:
    try:  # the grounding has its own module since 2026-12-24; a baseline commit may predate it
        from gideon_cd.planners import grounding as module
    except ImportError:
        from gideon_cd.planners import relaxed as module

    sim = _task(job)
    started = time.perf_counter()
    seed, shared = module._seed_atoms(sim.task)
    grounding = module.Grounding(sim, "needed", seed)
    seconds = time.perf_counter() - started
    return {"seconds": seconds, "seed": "superset" if shared else "init", "atoms": len(grounding.atoms)} | {
        "actions": len(grounding.actions),
        "same": digest([list(grounding.atoms), [str(a) for a in grounding.actions], [list(o) for o in grounding.ops]]),
    }


def _walk(sim, steps: int, seed: int) -> list:
    import random

    rng, state, states = random.Random(seed), sim.initial_state, [sim.initial_state]
    for _ in range(steps - 1):
        actions = sim.applicable(state)
        if not actions:
            break
        state = sim.apply(state, rng.choice(actions), check=False)
        states.append(state)
    return states


def child_eval(job: dict) -> dict:
    from gideon_cd.planners.relaxed import RelaxedTask

    sim = _task(job)
    states = _walk(sim, job["states"], job["seed"])
    started = time.perf_counter()
    relaxed = RelaxedTask(sim)
    built = time.perf_counter() - started
    started = time.perf_counter()
    values = [relaxed.evaluate(s) for s in states]
    seconds = time.perf_counter() - started
    same = digest([(h, [str(a) for a in helpful]) for h, helpful in values])
    return {"build_s": built, "evaluations": len(states), "seconds": seconds, "per_s": len(states) / seconds} | {
        "same": same
    }


def child_step(job: dict) -> dict:
    from gideon_cd.planners import helpful

    sim = _task(job)
    state, visits, taken, times = sim.initial_state, {sim.initial_state: 1}, [], []
    for _ in range(job["steps"]):
        if sim.goal_reached(state):
            break
        started = time.perf_counter()
        successors = {a: sim.apply(state, a, check=False) for a in sim.applicable(state)}
        ranked = helpful.ranked_helpful(sim, state)
        preferred = helpful.helpful_set(sim, state)
        allowed = helpful.allowed_actions(successors, visits, True, preferred)
        allowed_set = set(allowed)
        action = next((a for _, a in ranked if a in allowed_set), allowed[0] if allowed else None)
        times.append(time.perf_counter() - started)
        if action is None:
            break
        taken.append(str(action))
        state = successors[action]
        visits[state] = visits.get(state, 0) + 1
    later = times[1:] or times
    return {"steps": len(times), "first_ms": 1000 * times[0], "ms_per_step": 1000 * statistics.median(later)} | {
        "same": digest(taken)
    }


def child_search(job: dict) -> dict:
    from gideon_cd.planners import get_planner

    with tempfile.TemporaryDirectory(prefix="gideon-core-") as folder:
        from gideon_cd.resources import domain_path

        problem = Path(folder) / "problem.pddl"
        problem.write_text(job["problem_text"])
        planner = get_planner("builtin", weight=None)  # bench/scale.py's ff-greedy
        started = time.perf_counter()
        result = planner.solve(domain_path(job["domain"]), problem, time_limit=job["time_limit"])
        seconds = time.perf_counter() - started
    evaluated = result.stats.get("evaluated")
    plan = [str(a) for a in result.plan or []]
    return {"status": result.status, "seconds": seconds, "expanded": result.stats.get("expanded")} | {
        "evaluated": evaluated,
        "per_s": evaluated / seconds if evaluated else None,
        "length": len(plan) if result.solved else None,
        "same": digest([result.status, plan]),
    }


CHILDREN = {"ground": child_ground, "eval": child_eval, "step": child_step, "search": child_search}


def child_main() -> int:
    """``--child``: one job from stdin (pinned to the core it names), its figures as one JSON line."""
    job = json.loads(sys.stdin.read())
    os.sched_setaffinity(0, {job["cpu"]})
    print(json.dumps(CHILDREN[job["part"]](job)), flush=True)
    return 0


# --- the parent ------------------------------------------------------------------------------------------


def run_child(job: dict, pythonpath: str | None) -> dict:
    """One job in a fresh process; ``pythonpath``: the baseline worktree, else the checkout's package."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    env.pop("PYTHONPATH", None)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    limit = job.get("time_limit", 0) + CHILD_GRACE_S
    command = [sys.executable, str(Path(__file__).resolve()), "--child"]
    try:
        done = subprocess.run(command, input=json.dumps(job), capture_output=True, text=True, env=env, timeout=limit)
    except subprocess.TimeoutExpired:
        return {"error": f"killed after {limit:.0f} s", "killed_after": limit}
    lines = done.stdout.strip().splitlines()
    if done.returncode != 0 or not lines:
        return {"error": (done.stderr.strip().splitlines() or [f"exit code {done.returncode}"])[-1][:300]}
    return json.loads(lines[-1])


def make_worktree(commit: str, folder: Path) -> str:
    """A detached git worktree of ``commit`` in ``folder``; the commit's full hash."""
    full = subprocess.run(["git", "rev-parse", commit], cwd=ROOT, check=True, capture_output=True, text=True)
    subprocess.run(
        ["git", "worktree", "add", "--detach", str(folder), commit], cwd=ROOT, check=True, capture_output=True
    )
    return full.stdout.strip()


def remove_worktree(folder: Path) -> None:
    subprocess.run(["git", "worktree", "remove", "--force", str(folder)], cwd=ROOT, capture_output=True)


def jobs_for(args: argparse.Namespace) -> list[dict]:
    """Every (part, domain, size) cell, with its problem text."""
    jobs = []
    for domain in args.domains:
        for part in args.parts:
            for factor in args.ground_sizes if part == "ground" else args.sizes:
                problem = drawn_problems(domain, factor, 1, args.seed + round(factor * 1000))[0]
                job = {"part": part, "domain": domain, "factor": factor, "problem": problem.name, "cpu": args.cpu}
                job.update(problem_text=problem.text, states=args.states, steps=args.steps, seed=args.seed)
                job.update(time_limit=args.time_limit)
                jobs.append(job)
    return jobs


FIGURES = {  # part -> (the figure compared, its title, higher is better)
    "ground": ("seconds", "grounding s", False),
    "eval": ("per_s", "h_FF evaluations / s", True),
    "step": ("ms_per_step", "ms / step (helpful line)", False),
    "search": ("per_s", "ff-greedy evaluations / s", True),
}


def _cell(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.3g}" if value < 100 else f"{value:.0f}"
    return str(value)


def _speedup(value: float | str | None) -> str:
    return "" if not value else value if isinstance(value, str) else f"{value:.2f}x"


def summary_rows(rows: list[dict]) -> list[list[str]]:
    """One table row a cell: the figure at the baseline and now, their ratio (>1: faster now), same results."""
    table = []
    by_cell: dict[tuple, dict[str, dict]] = {}
    for row in rows:
        by_cell.setdefault((row["part"], row["domain"], row["factor"]), {})[row["version"]] = row
    for (part, domain, factor), versions in by_cell.items():
        base, new = versions.get("baseline", {}), versions.get("current", {})
        key, title, higher = FIGURES[part]
        b, n = base.get(key), new.get(key)
        speedup = None if not b or not n else (n / b if higher else b / n)
        if part == "ground" and "killed_after" in base and n:  # the baseline took longer than the child may
            b, speedup = f"> {base['killed_after']:.0f}", f"> {base['killed_after'] / n:.1f}x"
        extra = ""
        if part == "search":
            extra = " / ".join(
                f"{v.get('status')} {_cell(v.get('seconds'))} s len {v.get('length')}" for v in (base, new)
            )
        elif part == "step":
            extra = " / ".join(f"first {_cell(v.get('first_ms'))} ms, {v.get('steps')} steps" for v in (base, new))
        elif part == "ground":
            extra = f"{new.get('seed')}: {new.get('atoms')} atoms, {new.get('actions')} actions"
        elif part == "eval":
            extra = " / ".join(f"build {_cell(v.get('build_s'))} s" for v in (base, new))
        same = "yes" if base.get("same") and base.get("same") == new.get("same") else "no" if base.get("same") else ""
        errors = "; ".join(v["error"] for v in (base, new) if "error" in v)
        table.append(
            [title, domain, f"{factor:g}x", _cell(b), _cell(n), _speedup(speedup), same,
             errors or extra]
        )  # fmt: skip
    return table


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", required=True, help="the commit to compare against (a git worktree of it)")
    parser.add_argument("--domains", nargs="+", default=["blocksworld", "ferry"])
    parser.add_argument("--sizes", nargs="+", type=float, default=[1.0, 5.0, 10.0])
    parser.add_argument("--ground-sizes", nargs="+", type=float, default=[10.0, 20.0])
    parser.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS))
    parser.add_argument("--states", type=int, default=100, help="states of the walk h_FF is evaluated on")
    parser.add_argument("--steps", type=int, default=30, help="state-mode steps timed")
    parser.add_argument("--time-limit", type=float, default=30.0, help="seconds for the ff-greedy search")
    parser.add_argument("--seed", type=int, default=3700)
    parser.add_argument("--cpu", type=int, default=0, help="the core each child is pinned to")
    parser.add_argument("--out", type=Path, default=RESULTS / "core_speed")
    parser.add_argument("--summarise", action="store_true", help="only rewrite the summary from --out's summary.json")
    return parser.parse_args(argv)


def write_summary(out: Path, command: str, baseline: str, head: str, rows: list[dict]) -> str:
    """The table of ``rows`` as ``summary.md`` (with the command, commits and load) and ``summary.json``."""
    loads = [r["load"] for r in rows]
    header = ["figure", "domain", "size", "baseline", "now", "speed-up", "same", "notes (baseline / now)"]
    table = markdown_table(header, summary_rows(rows), right=(3, 4, 5))
    text = f"`{command}`\n\nBaseline: {baseline[:10]}; now: the checkout's package (working tree at {head[:10]}). "
    text += f"1-minute load average as children ended: {min(loads):.2f}-{max(loads):.2f}, "
    text += f"median {statistics.median(loads):.2f} (2 shared cores).\n\n{table}"
    summary = {"command": command, "baseline": baseline, "head": head, "rows": rows}
    write_results(out, {"summary.md": text, "summary.json": summary})
    return text


def main(argv: list[str] | None = None) -> int:
    if argv is None and sys.argv[1:] == ["--child"]:
        return child_main()
    args = parse_args(argv)
    if args.summarise:
        done = json.loads((args.out / "summary.json").read_text())
        print(write_summary(args.out, done["command"], done["baseline"], done["head"], done["rows"]))
        return 0
    jobs = jobs_for(args)
    rows: list[dict] = []
    args.out.mkdir(parents=True, exist_ok=True)
    log = args.out / "rows.jsonl"
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory(prefix="gideon-core-base-") as folder:
        worktree = Path(folder) / "baseline"
        baseline = make_worktree(args.baseline, worktree)
        try:
            with log.open("w", encoding="utf-8") as out:
                for job in jobs:
                    for version, path in (("baseline", str(worktree)), ("current", None)):
                        row = {k: job[k] for k in ("part", "domain", "factor", "problem")} | {"version": version}
                        row.update(run_child(job, path), load=round(os.getloadavg()[0], 2))
                        rows.append(row)
                        out.write(json.dumps(row) + "\n")
                        out.flush()
                        print(f"  {row}", file=sys.stderr, flush=True)
        finally:
            remove_worktree(worktree)
    print(write_summary(args.out, command_line(), baseline, head, rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
