"""``gideon-cd solve``: a planner over a folder, validated plan files, counts on stdout, resume, exit codes."""

from __future__ import annotations

import json
import shutil

import pytest

from gideon_cd.cli import main
from gideon_cd.pddl.validate import validate
from gideon_cd.resources import domain_path

BLOCKS = domain_path("blocksworld")
EXAMPLES = sorted(BLOCKS.parent.glob("examples/*.pddl"))[:2]
# b1 on b2 and b2 on b1 at once: no plan exists, and the search space is tiny
UNSOLVABLE = """(define (problem loop) (:domain blocksworld) (:objects b1 b2)
  (:init (handempty) (ontable b1) (ontable b2) (clear b1) (clear b2))
  (:goal (and (on b1 b2) (on b2 b1))))"""


@pytest.fixture
def problems(tmp_path):
    folder = tmp_path / "problems"
    folder.mkdir()
    for example in EXAMPLES:
        shutil.copy(example, folder / example.name)
    (folder / "loop.pddl").write_text(UNSOLVABLE)
    (folder / "notes.txt").write_text("not a problem")
    return folder


def solve(capsys, *argv) -> tuple[int, dict]:
    capsys.readouterr()
    code = main(["solve", *argv, "--planner", "builtin", "--quiet", "--workers", "1", "--time-limit", "30"])
    return code, json.loads(capsys.readouterr().out)


def test_solved_problems_get_valid_plan_files_and_a_failure_exits_1(problems, tmp_path, capsys):
    out = tmp_path / "plans"
    code, counts = solve(capsys, "blocksworld", "--problems", str(problems), "--out", str(out))
    assert code == 1
    assert counts == {"skipped": 0, "failed": 1, "solved": 2, "unsolvable": 1}
    assert sorted(p.name for p in out.glob("*.plan")) == [f"{e.stem}.plan" for e in EXAMPLES]
    for example in EXAMPLES:
        assert validate(str(BLOCKS), str(example), out / f"{example.stem}.plan").valid
    (failure,) = [json.loads(line) for line in (out / "solve.log").read_text().splitlines()]
    assert failure["problem"] == str(problems / "loop.pddl") and failure["status"] == "unsolvable"

    # A rerun skips the plans on disk and tries the failure again; without it, all is done: exit 0.
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("*.plan")}
    code, counts = solve(capsys, str(BLOCKS), "--problems", str(problems), "--out", str(out))
    assert (code, counts) == (1, {"skipped": 2, "failed": 1, "unsolvable": 1})
    assert {p: p.stat().st_mtime_ns for p in out.glob("*.plan")} == stamps
    (problems / "loop.pddl").unlink()
    assert solve(capsys, "blocksworld", "--problems", str(problems), "--out", str(out)) == (
        0,
        {"skipped": 2, "failed": 0},
    )


@pytest.mark.parametrize(
    "argv, message",
    [
        (["blocksworld", "--problems", "{tmp}/missing"], "missing: not a folder"),
        (["{tmp}/nodomain.pddl", "--problems", "{tmp}"], "nodomain.pddl: domain file not found"),
        (["blocksworld", "--problems", "{tmp}", "--planner", "no-such-planner"], "no-such-planner"),
    ],
)
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, argv, message):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(["solve", *argv, "--out", str(tmp_path / "out"), "--quiet"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("error: ") and message in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()
