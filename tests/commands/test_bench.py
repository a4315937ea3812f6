"""``gideon-cd bench``: what the command adds to the benchmark (default baselines, VAL lookup, the lines it
prints, the command it records, its argument checks).

The benchmark run itself (rows, summary, tables, plots, resume, models and modes) is checked
through this command in ``tests/benchmark/test_bench.py``.
"""

from __future__ import annotations

import json
import os
import stat
import sys

import pytest

from gideon_cd.benchmark import BASELINES
from gideon_cd.cli import main
from gideon_cd.planners import available_planners
from gideon_cd.resources import domain_path

BLOCKS = domain_path("blocksworld")


@pytest.fixture
def split(tmp_path):
    problem = BLOCKS.parent / "examples" / "problem_00002.pddl"
    record = {"instruction": BLOCKS.read_text(), "input": problem.read_text(), "output": "", "id": "bw2"}
    path = tmp_path / "test.json"
    path.write_text(json.dumps([record]))
    return path


def test_default_baselines_are_those_that_run_here_and_the_rest_are_named(split, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["bench", "--data", str(split), "--modes", "none", "--out", str(out), "--quiet"]) == 0
    stdout, err = capsys.readouterr()
    here = [b for b in BASELINES if b in available_planners()]
    missing = [b for b in BASELINES if b not in here]
    assert json.loads((out / "run.json").read_text())["baselines"] == here
    assert err == (f"note: skipping baselines that cannot run here: {', '.join(missing)}\n" if missing else "")
    lines = stdout.splitlines()
    assert lines[0] == f"{len(here)} runs done, 0 already in {out / 'results.jsonl'}"
    assert lines[1:-1] == [f"{name:>28}: 1/1 valid (100.0%)" for name in here]
    assert lines[-1] == f"tables: {out / 'summary.md'}"


def fake_validate(tmp_path, monkeypatch):
    """A ``Validate`` on PATH that accepts every plan, as VAL prints it (VAL itself is not installed here)."""
    exe = tmp_path / "bin" / "Validate"
    exe.parent.mkdir()
    exe.write_text("#!/bin/sh\necho 'Plan valid'\n")
    exe.chmod(exe.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("PATH", f"{exe.parent}{os.pathsep}{os.environ['PATH']}")
    return exe


def test_val_is_consulted_when_on_path_unless_no_val(split, tmp_path, monkeypatch):
    exe = fake_validate(tmp_path, monkeypatch)
    argv = ["bench", "--data", str(split), "--modes", "none", "--baselines", "builtin", "--quiet"]
    assert main([*argv, "--out", str(tmp_path / "val")]) == 0
    summary = json.loads((tmp_path / "val" / "summary.json").read_text())
    assert summary["config"]["val"] == str(exe) and summary["val"]["compared"] == summary["val"]["agree"] == 1
    assert main([*argv, "--no-val", "--out", str(tmp_path / "noval")]) == 0
    summary = json.loads((tmp_path / "noval" / "summary.json").read_text())
    assert summary["config"]["val"] is None and summary["val"]["compared"] == 0


def test_the_command_line_is_recorded_in_the_tables(split, tmp_path, monkeypatch):
    out = tmp_path / "out"
    argv = ["bench", "--data", str(split), "--modes", "none", "--baselines", "builtin", "--out", str(out), "--quiet"]
    monkeypatch.setattr(sys, "argv", ["gideon-cd", *argv])
    assert main(argv) == 0
    assert f"- command: `gideon-cd bench --data {split} --modes none" in (out / "summary.md").read_text()


@pytest.mark.parametrize(
    "options, message",
    [
        (["--limit", "0"], "error: --limit must be at least 1\n"),
        (["--max-steps", "0"], "error: --max-steps must be at least 1\n"),
        (["--time-limit", "0"], "error: --time-limit must be positive\n"),
        (["--modes", "none", "--baselines", "none"], "error: nothing to run: no modes and no baselines\n"),
        (["--modes", "state,beam"], "unknown benchmark mode 'beam'"),
        (["--modes", "none", "--baselines", "no-such-planner"], "no-such-planner"),
    ],
)
def test_bad_options_exit_2_with_one_line_before_anything_is_written(split, tmp_path, capsys, options, message):
    out = tmp_path / "out"
    assert main(["bench", "--data", str(split), *options, "--out", str(out), "--quiet"]) == 2
    stdout, err = capsys.readouterr()
    assert stdout == "" and err.startswith("error: ") and message in err and err.count("\n") == 1
    assert not out.exists()
