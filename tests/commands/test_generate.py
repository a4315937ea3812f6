"""``gideon-cd generate``: what the command adds to the generator (its checks, start index, summary line).

The generator's own guarantees through this command (same arguments, same files; a rerun
keeps what is there; ``--exclude``; a domain file needs ``--dpgc``) are checked in
``tests/data/test_generator.py``.
"""

from __future__ import annotations

import pytest

from gideon_cd.cli import main
from gideon_cd.data.dpgc import bundled_config
from gideon_cd.data.generator import ProblemGenerator
from gideon_cd.resources import domain_path


def test_start_index_names_and_draws_the_problems_of_those_indices(tmp_path, capsys):
    out = tmp_path / "p"
    assert main(["generate", "gripper", "-n", "2", "--start-index", "5", "--out", str(out), "--quiet"]) == 0
    assert sorted(f.name for f in out.iterdir()) == ["gripper_5.pddl", "gripper_6.pddl"]
    generator = ProblemGenerator(domain_path("gripper"), bundled_config("gripper"), 0)
    assert (out / "gripper_6.pddl").read_text() == generator.problem(6, set()).text
    assert capsys.readouterr().out.startswith(f"2 problem(s) written to {out}")


def test_zero_problems_make_the_folder_and_nothing_else(tmp_path, capsys):
    out = tmp_path / "new" / "folder"
    assert main(["generate", "gripper", "-n", "0", "--out", str(out)]) == 0
    assert out.is_dir() and list(out.iterdir()) == []
    assert capsys.readouterr().out == f"0 problem(s) written to {out}\n"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["gripper", "-n", "-1"], "error: -n must be >= 0, not -1\n"),
        (["gripper", "-n", "1", "--exclude", "{tmp}/missing"], "missing: not a folder\n"),
        (["gripper", "-n", "1", "--dpgc", "{tmp}/missing.json"], "missing.json: DPGC file not found\n"),
        (
            ["no_such_domain", "-n", "1"],
            "give --dpgc CONFIG for domain no_such_domain (bundled domains: blocksworld, ferry, gripper,",
        ),
        (
            ["no_such_domain", "-n", "1", "--dpgc", str(bundled_config("gripper"))],
            "no_such_domain: domain file not found\n",
        ),
    ],
)
def test_bad_input_exits_2_with_one_line_and_writes_no_problem(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(["generate", *argv, "--out", str(out), "--quiet"]) == 2
    stdout, err = capsys.readouterr()
    assert stdout == "" and err.startswith("error: ") and message in err and err.count("\n") == 1
    assert not list(out.glob("*.pddl"))
