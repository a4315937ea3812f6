"""``gideon-cd validate`` as a user runs it: exit codes, JSON, batch mode, one-line errors."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers.paths import CORE_FIXTURES

FIXTURES = CORE_FIXTURES
NOMACRO = FIXTURES / "joint_bar" / "no-macro"
BLOCKS = FIXTURES / "blocks.pddl"
BLOCKS_P1 = FIXTURES / "blocks-p1.pddl"
EXE = [shutil.which("gideon-cd")] if shutil.which("gideon-cd") else [sys.executable, "-m", "gideon_cd.cli"]


def run(*args: object) -> subprocess.CompletedProcess:
    return subprocess.run([*EXE, "validate", *map(str, args)], capture_output=True, text=True, timeout=120)


def plan_file(tmp_path: Path, text: str, name: str = "p.plan") -> Path:
    (tmp_path / name).write_text(text)
    return tmp_path / name


def assert_one_line_error(result: subprocess.CompletedProcess, part: str) -> None:
    assert result.returncode == 2, result
    assert "Traceback" not in result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and part in errors[0], result.stderr


def test_valid_plan_exits_0(tmp_path) -> None:
    result = run(NOMACRO / "domain.pddl", NOMACRO / "00001.pddl", NOMACRO / "00001.probe.plan")
    assert result.returncode == 0 and result.stdout.startswith("valid plan of ")


def test_bundled_domain_by_name() -> None:
    result = run("joint_bar", NOMACRO / "00001.pddl", NOMACRO / "00001.probe.plan")
    assert result.returncode == 0 and result.stdout.startswith("valid plan of ")


def test_invalid_plan_exits_1_with_reason(tmp_path) -> None:
    result = run(BLOCKS, BLOCKS_P1, plan_file(tmp_path, "(stack a b)\n(stack b b)\n"))
    assert result.returncode == 1
    assert result.stdout.strip() == "invalid: step 2 (stack b b): precondition false: (clear b) (not (= b b))"


def test_json_output(tmp_path) -> None:
    result = run(BLOCKS, BLOCKS_P1, plan_file(tmp_path, "(stack a zz)\n"), "--json")
    assert result.returncode == 1
    data = json.loads(result.stdout)
    assert data["valid"] is False and data["executable_steps"] == 0
    assert data["failure"]["kind"] == "unknown-object" and data["failure"]["step"] == 1
    ok = json.loads(run(BLOCKS, BLOCKS_P1, plan_file(tmp_path, "(stack a b)\n"), "--json").stdout)
    assert ok["valid"] is True and ok["goal_reached"] is True and ok["unmet_goals"] == []


@pytest.mark.parametrize(
    "which,content,part",
    [
        ("problem", None, "problem file not found"),
        ("problem", b"", "problem is empty"),
        ("problem", b"\x00\xff binary", "problem is a binary file"),
        (
            "problem",
            b"(define (problem x) (:domain blocks) (:objects a - blok) (:init) (:goal (and)))",
            ":1:52: undeclared type",
        ),
        ("domain", b"(define (domain d) (:predicates (p ?x))", "syntax error"),
        ("plan", b"(stack a b\n", ":1:11: not a plan"),
        ("plan", None, "plan file not found"),
    ],
)
def test_unreadable_input_exits_2_on_one_line(tmp_path, which, content, part) -> None:
    paths = {"domain": BLOCKS, "problem": BLOCKS_P1, "plan": plan_file(tmp_path, "(stack a b)\n")}
    paths[which] = tmp_path / f"bad-{which}"
    if content is not None:
        paths[which].write_bytes(content)
    result = run(paths["domain"], paths["problem"], paths["plan"])
    assert_one_line_error(result, part)
    if which != "plan" and content is not None:
        assert str(paths[which]) in result.stderr


def test_usage_errors_exit_2() -> None:
    assert_one_line_error(run(BLOCKS), "give DOMAIN PROBLEM PLAN")
    assert_one_line_error(run(BLOCKS, BLOCKS_P1, "--problems", FIXTURES), "batch mode takes")


@pytest.fixture()
def batch(tmp_path: Path) -> tuple[Path, Path]:
    problems, plans = tmp_path / "problems", tmp_path / "plans"
    problems.mkdir()
    plans.mkdir()
    for stem in ("00001", "00002"):
        shutil.copy(NOMACRO / f"{stem}.pddl", problems / f"{stem}.pddl")
    shutil.copy(NOMACRO / "00001.probe.plan", plans / "00001.plan")
    shutil.copy(NOMACRO / "00002.val.plan", plans / "00002.plan")
    shutil.copy(NOMACRO / "00002.pddl", problems / "cut.pddl")
    (plans / "cut.plan").write_text("".join((NOMACRO / "00002.probe.plan").read_text().splitlines(True)[:-1]))
    (problems / "broken.pddl").write_text("(define (problem broken) (:domain joint_bar) (:objects x - nothing)")
    (plans / "broken.plan").write_text("")
    shutil.copy(NOMACRO / "00001.pddl", problems / "noplan.pddl")
    return problems, plans


def test_batch_mode_json_lines(batch) -> None:
    problems, plans = batch
    result = run(NOMACRO / "domain.pddl", "--problems", problems, "--plans", plans, "--json")
    assert result.returncode == 1 and "Traceback" not in result.stderr
    *lines, summary = result.stdout.strip().splitlines()
    records = {Path(r["problem"]).stem: r for r in map(json.loads, lines)}
    assert sorted(records) == ["00001", "00002", "broken", "cut", "noplan"]
    assert summary == "2 valid, 3 invalid"
    for stem in ("00001", "00002"):
        r = records[stem]
        assert (
            r["valid"] and r["plan"] == str(plans / f"{stem}.plan") and r["problem"] == str(problems / f"{stem}.pddl")
        )
        assert r["executable_steps"] == r["plan_length"] and r["failure"] is None
    cut = records["cut"]
    assert not cut["valid"] and not cut["goal_reached"] and cut["unmet_goals"] and cut["failure"] is None
    assert not records["broken"]["valid"] and "broken.pddl:1:68: syntax error" in records["broken"]["error"]
    assert "plan file not found" in records["noplan"]["error"]


def test_batch_mode_text_and_all_valid(batch) -> None:
    problems, plans = batch
    for stem in ("cut", "broken", "noplan"):
        (problems / f"{stem}.pddl").unlink()
    shutil.copy(NOMACRO / "domain.pddl", problems / "domain.pddl")  # the domain beside its problems is skipped
    result = run(problems / "domain.pddl", "--problems", problems, "--plans", plans)
    assert result.returncode == 0
    assert result.stdout.splitlines() == [
        "00001.pddl: " + run(problems / "domain.pddl", problems / "00001.pddl", plans / "00001.plan").stdout.strip(),
        "00002.pddl: " + run(problems / "domain.pddl", problems / "00002.pddl", plans / "00002.plan").stdout.strip(),
        "2 valid, 0 invalid",
    ]


def test_batch_mode_bad_domain_or_folder_exits_2(batch, tmp_path) -> None:
    problems, plans = batch
    (tmp_path / "d.pddl").write_text("(define (domain d)")
    assert_one_line_error(run(tmp_path / "d.pddl", "--problems", problems, "--plans", plans), str(tmp_path / "d.pddl"))
    assert_one_line_error(run(BLOCKS, "--problems", tmp_path / "none", "--plans", plans), "not a folder")


def test_batch_mode_on_the_reference(reference_dir: Path) -> None:
    result = run(
        reference_dir / "domains" / "domain_m_25_B.pddl",
        "--problems",
        reference_dir / "macro" / "problems",
        "--plans",
        reference_dir / "macro" / "plans",
        "--json",
    )
    assert result.returncode == 1
    *lines, summary = result.stdout.strip().splitlines()
    assert summary == "97 valid, 3 invalid" and len(lines) == 100
    invalid = sorted(Path(r["problem"]).stem[-5:] for r in map(json.loads, lines) if not r["valid"])
    assert invalid == ["00020", "00043", "00078"]
