"""Planners: the builtin search, the Fast Downward and Probe adapters, the registry, failure statuses."""

from __future__ import annotations

import os
import random
import stat
from pathlib import Path

import pytest

from gideon_cd.errors import PlannerError
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.plan_text import format_plan, read_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.state import State
from gideon_cd.pddl.task import load_task, parse_task
from gideon_cd.pddl.validate import validate, validate_text
from gideon_cd.planners import (
    BuiltinPlanner,
    FastDownwardPlanner,
    PlanFailure,
    Planner,
    available_planners,
    get_planner,
    planner_names,
)
from gideon_cd.planners.relaxed import RelaxedTask
from gideon_cd.resources import domain_path, domains_dir
from tests.helpers.paths import CORE_FIXTURES

REFERENCE = Path("/work/shared/reference/joint-bar")
EXAMPLES = [
    (name, p)
    for name in ("joint_bar", "joint_bar_25")
    for p in sorted((domains_dir() / name / "examples").glob("*.pddl"))
]


def _example(name: str = "joint_bar", i: int = 1) -> tuple[Path, Path]:
    return domain_path(name), domains_dir() / name / "examples" / f"problem_0000{i}.pddl"


@pytest.mark.parametrize("name,problem", EXAMPLES, ids=[f"{n}-{p.stem}" for n, p in EXAMPLES])
def test_builtin_solves_bundled_examples_with_valid_plans(name, problem):
    result = get_planner("builtin").solve(domain_path(name), problem, time_limit=60)
    assert result.status == "solved", result.message
    report = validate_text(load_task(domain_path(name), problem), plan=format_plan(result.plan))
    assert report.valid
    # as short as the reference (Probe) plan or at most a little longer
    reference = read_plan(problem.with_suffix(".plan"))
    assert len(result.plan) <= 1.3 * len(reference.actions)


def test_builtin_is_deterministic():
    domain, problem = _example("joint_bar", 2)
    first = get_planner("builtin").solve(domain, problem)
    second = get_planner("builtin").solve(domain, problem)
    assert first.solved and first.plan == second.plan


def test_builtin_reports_unsolvable_when_goal_is_unreachable():
    domain, problem = _example()
    # no action adds (fixed ?j): the relaxation proves the goal unreachable
    text = problem.read_text().replace("(angle_joint angle285 joint1)", "(fixed joint1)")
    result = get_planner("builtin").solve(parse_task(domain.read_text(), text))
    assert result.status == "unsolvable"
    assert result.plan is None


def test_builtin_times_out_without_raising():
    domain, problem = _example("joint_bar", 2)
    result = get_planner("builtin").solve(domain, problem, time_limit=0.0)
    assert result.status == "timeout" and result.plan is None and "time limit" in result.message


def test_relaxed_heuristic_is_zero_at_goal_and_positive_before():
    domain, problem = _example()
    task = load_task(domain, problem)
    sim = Simulator(task)
    relaxed = RelaxedTask(sim)
    h0, helpful = relaxed.evaluate(sim.initial_state)
    assert h0 > 0 and helpful
    assert all(sim.is_applicable(sim.initial_state, a) for a in helpful)
    state = sim.initial_state
    for action in read_plan(problem.with_suffix(".plan")).actions:
        state = sim.apply(state, action)
    assert relaxed.evaluate(state)[0] == 0


@pytest.mark.parametrize("name", ["logistics", "gripper", "blocksworld"])
def test_trimmed_relaxation_gives_the_untrimmed_values_and_helpful_actions(name):
    # logistics' shared grounding holds operators no state of this problem fires; the
    # trimmed lists must change nothing, along random walks and from a state beyond them
    task = load_task(domain_path(name), domains_dir() / name / "examples" / "problem_00001.pddl")
    sim = Simulator(task)
    trimmed, full = RelaxedTask(sim), RelaxedTask(sim, trim=False)
    assert (trimmed._live_pre_of is not trimmed.pre_of) == (name == "logistics")
    rng = random.Random(0)
    for _ in range(3):
        state = sim.initial_state
        for _ in range(40):
            assert trimmed.evaluate(state) == full.evaluate(state)
            state = sim.apply(state, rng.choice(sim.applicable(state)))
    if name == "logistics":  # an airplane where it can never fly: outside what the trimmed lists cover
        moved = {("at", "plane1", "loc1"), ("at", "pkg3", "loc4")}
        beyond = State(set(sim.initial_state) - moved | {("at", "plane1", "loc2"), ("in", "pkg3", "plane1")})
        h, helpful = trimmed.evaluate(beyond)
        assert (h, helpful) == full.evaluate(beyond)
        assert GroundAction("unload-airplane", ("pkg3", "plane1", "loc2")) in helpful  # a trimmed operator


class _Wrong(Planner):
    """Returns a plan that is not executable: the base class must catch it."""

    name = "wrong"

    def _plan(self, task, time_limit, memory_limit_mb, stats):
        return [GroundAction("release-links", ("link1", "link2", "joint1", "gleft", "gright"))]


class _Broken(Planner):
    name = "broken"

    def _plan(self, task, time_limit, memory_limit_mb, stats):
        raise RuntimeError("segfault-ish")


class _Failing(Planner):
    name = "failing"

    def _plan(self, task, time_limit, memory_limit_mb, stats):
        raise PlanFailure("memory", "too big")


@pytest.mark.parametrize(
    "planner,status",
    [(_Wrong(), "invalid"), (_Broken(), "crash"), (_Failing(), "memory")],
    ids=["invalid", "crash", "memory"],
)
def test_failures_become_statuses_never_exceptions(planner, status):
    result = planner.solve(*_example())
    assert result.status == status and result.plan is None and result.message


def test_registry_names_aliases_and_unknown():
    assert {"builtin", "fast-downward", "probe", "lapkt"} <= set(planner_names())
    assert "builtin" in available_planners() and "fast-downward" in available_planners()
    assert isinstance(get_planner("lama-first"), FastDownwardPlanner)
    assert isinstance(get_planner("builtin", weight=None), BuiltinPlanner)
    with pytest.raises(PlannerError, match="unknown planner"):
        get_planner("nope")
    with pytest.raises(PlannerError, match="bad options"):
        get_planner("builtin", colour="red")


def _fake_probe(folder: Path, plan_text: str) -> Path:
    """A stand-in ``probe`` executable that prints a fixed plan (it tests our adapter, not Probe)."""
    script = folder / "probe"
    (folder / "plan.txt").write_text(plan_text)
    script.write_text(
        "#!/bin/sh\n"
        'while [ $# -gt 0 ]; do case "$1" in -o) out="$2"; shift;; esac; shift; done\n'
        "test -f domain.pddl && test -f problem.pddl || exit 3\n"
        f'cat "{folder / "plan.txt"}"\n'
    )
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    return script


def test_probe_adapter_converts_upper_case_output(tmp_path):
    domain, problem = _example()
    upper = problem.with_suffix(".plan").read_text().upper()
    assert upper.startswith("(MOVE")
    planner = get_planner("probe", executable=_fake_probe(tmp_path, "; probe output\n" + upper))
    result = planner.solve(domain, problem)
    assert result.status == "solved", result.message
    assert format_plan(result.plan) == format_plan(read_plan(problem.with_suffix(".plan")).actions)
    assert format_plan(result.plan).startswith("(move-link-to-central ")


def test_probe_adapter_rejects_a_wrong_plan_and_reports_absence(tmp_path, monkeypatch):
    domain, problem = _example()
    other = _example("joint_bar", 2)[1].with_suffix(".plan").read_text().upper()
    result = get_planner("probe", executable=_fake_probe(tmp_path, other)).solve(domain, problem)
    assert result.status == "invalid"
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    missing = get_planner("probe").solve(domain, problem)
    assert missing.status == "unavailable" and "probe" in missing.message
    assert "probe" not in available_planners()


def test_probe_on_path_is_found(tmp_path, monkeypatch):
    domain, problem = _example("joint_bar", 3)
    _fake_probe(tmp_path, problem.with_suffix(".plan").read_text().upper())
    monkeypatch.setenv("PATH", str(tmp_path) + os.pathsep + os.environ["PATH"])
    assert "probe" in available_planners()
    assert get_planner("probe").solve(domain, problem).status == "solved"


@pytest.mark.slow
def test_fast_downward_solves_the_quirky_reference_domain():
    """The reference domain writes ``?j -joint``; FD gets our canonical re-serialisation instead.

    On a problem with four angles, not 24: FD's translator grounds the angle pairs of every
    turn, and takes several times longer on the 24 (the time limit test relies on that).
    """
    domain = REFERENCE / "domains" / "domain_m_0.pddl"
    if not domain.is_file():
        domain = domain_path("joint_bar")
    problem = CORE_FIXTURES / "joint_bar" / "no-macro" / "four-angles.pddl"
    result = get_planner("fast-downward").solve(domain, problem, time_limit=120)
    assert result.status == "solved", result.message
    assert validate_text(load_task(domain, problem), plan=format_plan(result.plan)).valid


@pytest.mark.slow
def test_fast_downward_time_limit_is_a_status():
    # its translator alone needs several seconds on joint_bar (conditional effects)
    result = get_planner("fast-downward").solve(*_example("joint_bar", 2), time_limit=1)
    assert result.status == "timeout", result.message
    assert result.plan is None


@pytest.mark.slow
def test_lapkt_bfws_when_installed():
    planner = get_planner("lapkt")
    if not planner.available()[0]:
        pytest.skip(planner.available()[1])
    domain, problem = _example()
    result = planner.solve(domain, problem, time_limit=120)
    assert result.status == "solved", result.message
    assert validate_text(load_task(domain, problem), plan=format_plan(result.plan)).valid


def test_solve_command_writes_validated_plans_and_skips_on_rerun(tmp_path, capsys):
    import json as _json
    import shutil

    from gideon_cd.cli import main

    problems = tmp_path / "problems"
    problems.mkdir()
    for p in sorted((domains_dir() / "joint_bar" / "examples").glob("*.pddl"))[:2]:
        shutil.copy(p, problems / p.name)
    (problems / "broken.pddl").write_text("(define (problem broken) (:domain joint_bar) (:objects x - link)\n")
    out = tmp_path / "plans"
    args = ["solve", str(domain_path("joint_bar")), "--problems", str(problems), "--out", str(out)]
    args += ["--planner", "builtin", "--workers", "2", "--quiet"]
    assert main(args) == 1  # one problem failed
    counts = _json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert counts["solved"] == 2 and counts["failed"] == 1 and counts["crash"] == 1
    assert sorted(p.name for p in out.glob("*.plan")) == ["problem_00001.plan", "problem_00002.plan"]
    for plan in out.glob("*.plan"):
        assert validate(domain_path("joint_bar"), problems / f"{plan.stem}.pddl", plan).valid
    assert "broken.pddl" in (out / "solve.log").read_text()
    (problems / "broken.pddl").unlink()
    assert main(args) == 0
    assert _json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == {"skipped": 2, "failed": 0}
    # A bundled domain may be named instead of given by path, as in `gideon-cd generate`.
    assert main(["solve", "joint_bar", *args[2:]]) == 0
    assert _json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == {"skipped": 2, "failed": 0}


@pytest.mark.slow
def test_fast_downward_memory_limit_is_a_status(tmp_path):
    """40 MB: enough for FD's translator to start, not to ground 40**4 actions (which it reaches in 1-3 s)."""
    domain, problem = tmp_path / "wide.pddl", tmp_path / "wide-p.pddl"
    domain.write_text(
        "(define (domain wide) (:requirements :strips) (:predicates (p ?a ?b ?c ?d) (q ?a))\n"
        "  (:action link :parameters (?a ?b ?c ?d) :precondition (q ?a) :effect (p ?a ?b ?c ?d)))\n"
    )
    objects = [f"o{i}" for i in range(40)]
    problem.write_text(
        f"(define (problem wide-p) (:domain wide) (:objects {' '.join(objects)})\n"
        f"  (:init {' '.join(f'(q {o})' for o in objects)}) (:goal (p o1 o2 o3 o4)))\n"
    )
    result = get_planner("fast-downward").solve(domain, problem, time_limit=60, memory_limit_mb=40)
    assert result.status == "memory", result.message
    assert result.plan is None and "40 MB" in result.message
