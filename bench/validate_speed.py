"""How fast gideon-cd validates plans: the 200 joint-bar reference plans, repeatedly.

Measures, in one run:
  * tarski-only loading (no domain cache, no fast problem reader) + validation: the in-run baseline;
  * load + validate end to end (``gideon_cd.validate`` on paths, as the CLI does);
  * validate only (tasks already loaded: parse the plan, build the simulator, replay);
  * ``Simulator.applicable(state)`` on every state along those plans (median, p90, max);
  * peak RSS of the process before and after the unified-planning comparison;
  * unified-planning's ``SequentialPlanValidator`` on a few of the same plans (given gideon-cd's
    canonical re-serialisation, since its reader is not guaranteed to accept ``?j -joint``),
    checking that it agrees on validity, for the per-plan speed ratio.

Targets (issue 2): >= 200 plans/s, median applicable <= 1 ms, peak RSS < 300 MB.

    python3 bench/validate_speed.py [--reference DIR] [--repeat 5] [--up-plans 2] [--out DIR]
"""

from __future__ import annotations

import argparse
import platform
import resource
import statistics
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from common import REFERENCE, RESULTS, command_line, percentile, write_results

from gideon_cd.pddl.plan_text import read_plan
from gideon_cd.pddl.simulator import Simulator, State
from gideon_cd.pddl.task import Task, load_task
from gideon_cd.pddl.validate import replay, validate
from gideon_cd.pddl.writer import write_domain, write_problem

INVALID_MACRO = {"00020", "00043", "00078"}


@dataclass(frozen=True)
class Case:
    domain: Path
    problem: Path
    plan: Path

    @property
    def expected_valid(self) -> bool:
        return not (self.domain.name == "domain_m_25_B.pddl" and self.problem.stem[-5:] in INVALID_MACRO)


def reference_cases(reference: Path) -> list[Case]:
    """100 NO-MACRO plans (Probe's upper-case spelling) and 100 MACRO plans (VAL's timestamps)."""
    cases = []
    for domain, folder, plans in (
        ("domain_m_0.pddl", "no-macro", "plans-probe-raw"),
        ("domain_m_25_B.pddl", "macro", "plans"),
    ):
        for problem in sorted((reference / folder / "problems").glob("*.pddl")):
            cases.append(
                Case(reference / "domains" / domain, problem, reference / folder / plans / f"{problem.stem}.plan")
            )
    return cases


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def check(case: Case, valid: bool) -> None:
    if valid != case.expected_valid:
        raise SystemExit(f"wrong verdict for {case.plan}: valid={valid}")


def time_tarski_only(cases: list[Case]) -> float:
    start = time.perf_counter()
    for case in cases:
        task = load_task(case.domain, case.problem, cache=False)
        check(case, validate(task, plan=case.plan).valid)
    return time.perf_counter() - start


def time_end_to_end(cases: list[Case], repeat: int) -> float:
    start = time.perf_counter()
    for _ in range(repeat):
        for case in cases:
            check(case, validate(case.domain, case.problem, case.plan).valid)
    return time.perf_counter() - start


def time_validate_only(cases: list[Case], tasks: list[Task], repeat: int) -> float:
    start = time.perf_counter()
    for _ in range(repeat):
        for case, task in zip(cases, tasks):
            check(case, replay(Simulator(task), list(read_plan(case.plan).steps)).valid)
    return time.perf_counter() - start


def applicable_times(cases: list[Case], tasks: list[Task]) -> list[float]:
    """Seconds per ``applicable`` call on every state along every plan (fresh State: its index is built)."""
    times = []
    for case, task in zip(cases, tasks):
        sim = Simulator(task)
        state = sim.initial_state
        for action in read_plan(case.plan).actions:
            fresh = State(state)
            start = time.perf_counter()
            options = sim.applicable(fresh)
            times.append(time.perf_counter() - start)
            if action not in options:
                break  # an invalid reference plan: its first step is not applicable
            state = sim.apply(state, action, check=False)
    return times


def time_unified_planning(cases: list[Case]) -> list[dict]:
    import unified_planning.shortcuts as up_shortcuts
    from unified_planning.engines import SequentialPlanValidator
    from unified_planning.engines.results import ValidationResultStatus
    from unified_planning.io import PDDLReader
    from unified_planning.plans import ActionInstance, SequentialPlan

    up_shortcuts.get_environment().credits_stream = None
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in cases:
            task = load_task(case.domain, case.problem)
            (Path(tmp) / "d.pddl").write_text(write_domain(task))
            (Path(tmp) / "p.pddl").write_text(write_problem(task))
            actions = read_plan(case.plan).actions
            start = time.perf_counter()
            problem = PDDLReader().parse_problem(str(Path(tmp) / "d.pddl"), str(Path(tmp) / "p.pddl"))
            plan = SequentialPlan(
                [ActionInstance(problem.action(a.name), [problem.object(x) for x in a.args]) for a in actions]
            )
            result = SequentialPlanValidator().validate(problem, plan)
            seconds = time.perf_counter() - start
            up_valid = result.status == ValidationResultStatus.VALID
            rows.append(
                {
                    "plan": str(case.plan),
                    "steps": len(actions),
                    "up_seconds": seconds,
                    "up_valid": up_valid,
                    "gideon_valid": validate(task, plan=case.plan).valid,
                }
            )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--reference", type=Path, default=REFERENCE)
    parser.add_argument("--repeat", type=int, default=5, help="passes over the 200 plans (default 5)")
    parser.add_argument("--up-plans", type=int, default=2, help="plans given to unified-planning (0 skips it)")
    parser.add_argument("--out", type=Path, default=RESULTS / "validate_speed")
    args = parser.parse_args(argv)
    warnings.simplefilter("ignore")  # every reference problem says (:domain joint_bar); that is expected

    cases = reference_cases(args.reference)
    if len(cases) != 200:
        raise SystemExit(f"expected 200 reference plans under {args.reference}, found {len(cases)}")
    steps = sum(len(read_plan(c.plan).steps) for c in cases)

    tarski_cases = cases[::10]
    tarski_s = time_tarski_only(tarski_cases)
    end_to_end_s = time_end_to_end(cases, args.repeat)
    tasks = [load_task(c.domain, c.problem) for c in cases]
    validate_only_s = time_validate_only(cases, tasks, args.repeat)
    app = applicable_times(cases, tasks)
    rss_gideon = peak_rss_mb()

    up_order = [cases[0], cases[100 + 19], cases[100], cases[1]]  # no-macro, the invalid macro 00020, ...
    up_rows = time_unified_planning(up_order[: args.up_plans]) if args.up_plans else []
    for row, case in zip(up_rows, up_order):
        start = time.perf_counter()
        for _ in range(20):
            validate(case.domain, case.problem, case.plan)
        row["gideon_seconds"] = (time.perf_counter() - start) / 20
        row["ratio"] = row["up_seconds"] / row["gideon_seconds"]
    rss_total = peak_rss_mb()

    n = len(cases) * args.repeat
    results = {
        "command": command_line(argv),
        "python": platform.python_version(),
        "machine": platform.machine(),
        "plans": len(cases),
        "steps": steps,
        "repeat": args.repeat,
        "tarski_only_plans_per_s": len(tarski_cases) / tarski_s,
        "load_and_validate_plans_per_s": n / end_to_end_s,
        "load_and_validate_us_per_step": end_to_end_s / (steps * args.repeat) * 1e6,
        "validate_only_plans_per_s": n / validate_only_s,
        "validate_only_us_per_step": validate_only_s / (steps * args.repeat) * 1e6,
        "speedup_vs_tarski_only": (n / end_to_end_s) / (len(tarski_cases) / tarski_s),
        "applicable_calls": len(app),
        "applicable_median_ms": statistics.median(app) * 1e3,
        "applicable_p90_ms": percentile(app, 90) * 1e3,
        "applicable_max_ms": max(app) * 1e3,
        "peak_rss_mb_gideon": rss_gideon,
        "peak_rss_mb_with_up": rss_total,
        "unified_planning": up_rows,
        "targets": {"plans_per_s": 200, "applicable_median_ms": 1.0, "peak_rss_mb": 300},
    }
    table = format_table(results)
    print(table)
    write_results(args.out, {"results.json": results, "table.txt": table + "\n"})
    return 0


def format_table(r: dict) -> str:
    t = r["targets"]
    rows = [
        ("tarski-only load + validate (baseline)", f"{r['tarski_only_plans_per_s']:.1f} plans/s", ""),
        (
            "load + validate (gideon_cd.validate)",
            f"{r['load_and_validate_plans_per_s']:.1f} plans/s, {r['load_and_validate_us_per_step']:.0f} us/step",
            f">= {t['plans_per_s']} plans/s; {r['speedup_vs_tarski_only']:.1f}x baseline",
        ),
        (
            "validate only (tasks loaded)",
            f"{r['validate_only_plans_per_s']:.1f} plans/s, {r['validate_only_us_per_step']:.0f} us/step",
            "",
        ),
        (
            f"applicable(state), {r['applicable_calls']} states",
            f"median {r['applicable_median_ms']:.3f} ms, p90 {r['applicable_p90_ms']:.3f}, "
            f"max {r['applicable_max_ms']:.3f}",
            f"median <= {t['applicable_median_ms']} ms",
        ),
        ("peak RSS (gideon-cd part)", f"{r['peak_rss_mb_gideon']:.0f} MB", f"< {t['peak_rss_mb']} MB"),
        ("peak RSS (whole run, with unified-planning)", f"{r['peak_rss_mb_with_up']:.0f} MB", ""),
    ]
    for row in r["unified_planning"]:
        rows.append(
            (
                f"unified-planning {Path(row['plan']).parent.parent.name}/{Path(row['plan']).stem[-5:]} "
                f"({row['steps']} steps)",
                f"{row['up_seconds']:.2f} s vs gideon-cd {row['gideon_seconds'] * 1e3:.1f} ms = {row['ratio']:.0f}x",
                f"agree: {row['up_valid'] == row['gideon_valid']} (valid={row['gideon_valid']})",
            )
        )
    width = [max(len(x[i]) for x in rows) for i in range(3)]
    lines = [f"$ {r['command']}", f"{r['plans']} reference plans, {r['steps']} steps, x{r['repeat']} passes", ""]
    lines += [f"{a:<{width[0]}}  {b:<{width[1]}}  {c}".rstrip() for a, b, c in rows]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
