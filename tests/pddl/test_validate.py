"""Validation: every reference plan, and every kind of failure reported exactly."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import pytest

from gideon_cd.errors import PDDLError, PlanSyntaxError
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.plan_text import format_plan, parse_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import load_task
from gideon_cd.pddl.validate import replay, validate, validate_text
from tests.helpers.paths import CORE_FIXTURES

FIXTURES = CORE_FIXTURES
JB = FIXTURES / "joint_bar"
NOMACRO = JB / "no-macro" / "domain.pddl"
MACRO = JB / "macro" / "domain.pddl"
# The three reference MACRO plans that are genuinely invalid: what is false at their first step.
INVALID_MACRO = {
    "00020": (
        "(increase_angle_first_child_45 link2 link1 joint1 angle330 angle345 angle0 angle15 gleft gright)",
        ("(in-centre joint1)", "(angle_joint angle330 joint1)"),
    ),
    "00043": (
        "(link-to-central-grasp link2 link1 joint1 joint1 gleft gright)",
        ("(in-centre joint1)", "(free gleft)", "(free gright)", "(not (in-hand link2))", "(not (in-hand link1))"),
    ),
    "00078": ("(link-to-central-grasp link2 link1 joint1 joint1 gleft gright)", ("(in-centre joint1)",)),
}


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # reference problems say (:domain joint_bar) for either domain
        yield


def test_committed_reference_plans() -> None:
    for spelling in ("probe", "val"):
        for stem in ("00001", "00002"):
            report = validate(NOMACRO, JB / "no-macro" / f"{stem}.pddl", JB / "no-macro" / f"{stem}.{spelling}.plan")
            assert report.valid and report.goal_reached and report.failure is None and report.unmet_goals == ()
            assert report.executable_steps == report.plan_length > 0
    assert validate(MACRO, JB / "macro" / "00001.pddl", JB / "macro" / "00001.plan").valid
    report = validate(MACRO, JB / "macro" / "00020.pddl", JB / "macro" / "00020.plan")
    assert not report.valid and report.executable_steps == 0
    assert (report.failure.step, report.failure.action, report.failure.false_preconditions) == (
        1,
        *INVALID_MACRO["00020"],
    )


def test_all_reference_plans(reference_dir: Path) -> None:
    nomacro = reference_dir / "domains" / "domain_m_0.pddl"
    macro = reference_dir / "domains" / "domain_m_25_B.pddl"
    checked = 0
    for problem in sorted((reference_dir / "no-macro" / "problems").glob("*.pddl")):
        for folder in ("plans-probe-raw", "plans-val-format"):
            report = validate(nomacro, problem, reference_dir / "no-macro" / folder / f"{problem.stem}.plan")
            assert report.valid, (problem.name, folder, report.summary())
            checked += 1
    for problem in sorted((reference_dir / "macro" / "problems").glob("*.pddl")):
        report = validate(macro, problem, reference_dir / "macro" / "plans" / f"{problem.stem}.plan")
        stem = problem.stem.rsplit("_", 1)[1]
        if stem in INVALID_MACRO:
            assert not report.valid and report.failure.kind == "precondition"
            assert (report.failure.step, report.failure.action, report.failure.false_preconditions) == (
                1,
                *INVALID_MACRO[stem],
            )
        else:
            assert report.valid, (problem.name, report.summary())
        checked += 1
    assert checked == 300


# --- failures on the small blocks fixture -----------------------------------------------------

BLOCKS = FIXTURES / "blocks.pddl"
BLOCKS_P1 = FIXTURES / "blocks-p1.pddl"


def blocks(plan: str):
    """The report for plan text on the blocks fixture."""
    return validate_text(load_task(BLOCKS, BLOCKS_P1), plan=plan)


@pytest.mark.parametrize(
    "plan,kind,message",
    [
        ("(stack a b)\n(fly a)\n", "unknown-action", "unknown action 'fly'"),
        ("(stack a)\n", "wrong-arity", "'stack' takes 2 arguments, got 1"),
        ("(stack a zz)\n", "unknown-object", "unknown object 'zz' (argument 2)"),
        ("(stack t a)\n", "wrong-type", "argument 1 (?x) must be of type block, 't' is a table"),
    ],
)
def test_ill_formed_steps(plan, kind, message) -> None:
    report = blocks(plan)
    failure = report.failure
    assert not report.valid and failure.kind == kind and failure.message == message
    assert failure.step == report.executable_steps + 1 == len(plan.splitlines())
    assert failure.line == failure.step and failure.column == 1
    assert failure.false_preconditions == ()


def test_false_precondition_lists_exactly_the_false_atoms() -> None:
    report = blocks("(stack a b)\n(stack b b)\n")
    failure = report.failure
    assert (failure.step, failure.action, failure.kind) == (2, "(stack b b)", "precondition")
    assert failure.false_preconditions == ("(clear b)", "(not (= b b))")  # (clear ?x), (clear ?y): listed once
    assert report.executable_steps == 1 and not report.goal_reached
    assert report.summary() == "invalid: step 2 (stack b b): precondition false: (clear b) (not (= b b))"
    again = blocks("(stack a b)\n(stack a b)\n").failure
    assert again.false_preconditions == ("(clear b)",)  # (clear a) still holds and is not listed


def test_goal_not_reached() -> None:
    report = blocks("(stack b a)\n")
    assert not report.valid and report.failure is None and report.executable_steps == 1
    assert report.unmet_goals == ("(on a b)",)
    assert report.summary() == "invalid: goal not reached after 1 steps; unmet: (on a b)"
    empty = blocks("")
    assert not empty.valid and empty.plan_length == 0 and empty.unmet_goals == ("(on a b)",)


def test_adl_goal_formula_and_unmet_goals() -> None:
    task = load_task(FIXTURES / "adl.pddl", FIXTURES / "adl-p1.pddl")
    plan = [
        "(pick k1 hall)",
        "(move hall kitchen)",
        "(pick master kitchen)",
        "(move kitchen vault)",  # locked: allowed because k1 opens it
        "(light vault)",  # every key that opens the vault is held
        "(drop-all vault)",
    ]
    report = validate_text(task, plan=format_plan(plan))
    assert report.valid, report.summary()
    assert ("inside", "master", "crate") in report.final_state and ("at", "master", "vault") in report.final_state
    half = validate_text(task, plan=format_plan(plan[:5]))
    assert half.failure is None and half.unmet_goals == (
        "(exists (?i - item) (and (at ?i vault) (inside ?i crate)))",
        "(not (holding k1))",
    )
    early = validate_text(task, plan=format_plan(plan[:3] + plan[4:]))
    assert early.failure.step == 4 and early.failure.false_preconditions == ("(robot-at vault)",)


def test_report_to_dict_is_json() -> None:
    report = blocks("(stack b b)\n")
    data = json.loads(json.dumps(report.to_dict()))
    assert data["valid"] is False and data["failure"]["false_preconditions"] == ["(not (= b b))"]
    assert set(data) >= {"valid", "plan_length", "executable_steps", "goal_reached", "unmet_goals", "failure"}
    assert "final_state" not in data


def test_files_text_or_a_task(tmp_path) -> None:
    (tmp_path / "p.plan").write_text("(STACK A B)\n")
    assert validate(BLOCKS, BLOCKS_P1, tmp_path / "p.plan").valid  # files
    assert validate(str(BLOCKS), str(BLOCKS_P1), str(tmp_path / "p.plan")).valid
    assert validate_text(BLOCKS.read_text(), BLOCKS_P1.read_text(), "(stack a b)").valid  # text
    task = load_task(BLOCKS, BLOCKS_P1)
    assert validate(task, plan=tmp_path / "p.plan").valid and validate_text(task, plan="(stack a b)\n").valid
    with pytest.raises(PlanSyntaxError, match="this is text, not a path"):
        validate(task, plan="(stack a b)\n")  # text is never taken for a file, nor a file for text
    with pytest.raises(PDDLError) as info:
        validate_text(str(BLOCKS), BLOCKS_P1.read_text(), "")
    assert info.value.file == "<domain>"
    sim = Simulator(task)
    assert replay(sim, [GroundAction("stack", ("a", "b"))]).valid
    assert replay(sim, parse_plan("(stack a b)").steps).valid


def test_bad_inputs_raise_located_errors(tmp_path) -> None:
    with pytest.raises(PlanSyntaxError) as info:
        blocks("(stack a b\n")
    assert (info.value.line, info.value.column) == (1, 11)
    with pytest.raises(PDDLError, match="not found"):
        validate(tmp_path / "none.pddl", BLOCKS_P1, tmp_path / "p.plan")
    with pytest.raises(PlanSyntaxError, match="plan file not found") as info:
        validate(BLOCKS, BLOCKS_P1, tmp_path / "p.plan")
    assert info.value.file == str(tmp_path / "p.plan")


def test_bundled_example_plans_validate() -> None:
    from gideon_cd.resources import bundled_domains, domain_path

    checked = 0
    for name in bundled_domains():
        for plan in sorted((domain_path(name).parent / "examples").glob("*.plan")):
            report = validate(domain_path(name), plan.with_suffix(".pddl"), plan)
            assert report.valid, (name, plan.name, report.summary())
            checked += 1
    assert checked >= 6


def test_check_step_fails_closed_when_no_false_conjunct_is_named() -> None:
    """A false precondition is a failure even when the conjunct-by-conjunct account comes back empty."""
    from gideon_cd.pddl.validate import check_step

    class Unexplained(Simulator):
        def false_preconditions(self, state, action):  # an account that disagrees with holds()
            return []

    sim = Unexplained(load_task(BLOCKS, BLOCKS_P1))
    failure = check_step(sim, sim.initial_state, GroundAction("stack", ("b", "b")), 1)
    assert failure is not None and failure.kind == "precondition" and failure.message == "precondition false"
    assert failure.false_preconditions == ()
    assert check_step(sim, sim.initial_state, GroundAction("stack", ("a", "b")), 1) is None
