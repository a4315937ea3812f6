"""Solving a folder of problems as a library call: counts, what it refuses before any work, an empty folder.

Plan files, the failure log, resume and exit codes through ``gideon-cd solve`` are checked in
``tests/commands/test_solve.py``.
"""

from __future__ import annotations

import shutil

import pytest

from gideon_cd.data.solve import solve_folder
from gideon_cd.errors import GideonError
from gideon_cd.resources import domain_path

BLOCKS = domain_path("blocksworld")


def test_counts_per_status_and_nothing_to_do_twice(tmp_path):
    problems = tmp_path / "problems"
    problems.mkdir()
    for example in sorted(BLOCKS.parent.glob("examples/*.pddl"))[:2]:
        shutil.copy(example, problems)
    out = tmp_path / "plans"
    counts = solve_folder(BLOCKS, problems, out, planner="builtin", workers=1, progress=False)
    assert counts == {"skipped": 0, "failed": 0, "solved": 2}
    assert solve_folder(BLOCKS, problems, out, planner="builtin", workers=1, progress=False) == {
        "skipped": 2,
        "failed": 0,
    }
    assert not (out / "solve.log").exists()  # no failure, no log


def test_an_empty_folder_makes_the_output_folder_and_solves_nothing(tmp_path):
    (tmp_path / "empty").mkdir()
    counts = solve_folder(BLOCKS, tmp_path / "empty", tmp_path / "out", planner="builtin", progress=False)
    assert counts == {"skipped": 0, "failed": 0} and (tmp_path / "out").is_dir()


def test_an_unknown_planner_is_refused_before_the_output_folder_is_made(tmp_path):
    with pytest.raises(GideonError, match="no-such-planner"):
        solve_folder(BLOCKS, tmp_path, tmp_path / "out", planner="no-such-planner", progress=False)
    assert not (tmp_path / "out").exists()
