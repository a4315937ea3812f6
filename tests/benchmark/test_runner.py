"""``run_benchmark`` beyond what ``test_bench.py`` checks end to end: the outcome it returns, a run over part of
the results on disk, and runs it refuses.
"""

from __future__ import annotations

import json

import pytest

from gideon_cd.benchmark import BenchConfig, RunSettings, run_benchmark
from gideon_cd.cli import main
from gideon_cd.errors import GideonError
from gideon_cd.planners import available_planners
from gideon_cd.resources import domain_path

BLOCKS = domain_path("blocksworld")


@pytest.fixture
def split(tmp_path):
    records = [
        {"instruction": BLOCKS.read_text(), "input": problem.read_text(), "output": "", "id": problem.stem}
        for problem in sorted(BLOCKS.parent.glob("examples/*.pddl"))[:2]
    ]
    path = tmp_path / "test.json"
    path.write_text(json.dumps(records))
    return path


def test_the_outcome_counts_runs_and_names_the_files_and_a_limit_summarises_its_problems_only(split, tmp_path):
    out = tmp_path / "out"
    config = BenchConfig(data=split, out=out, models=[], baselines=("builtin",), settings=RunSettings(time_limit=30))
    outcome = run_benchmark(config, progress=False)
    assert (outcome.ran, outcome.skipped) == (2, 0)
    names = [f.name for f in outcome.files]
    assert names[:3] == ["results.jsonl", "summary.json", "summary.md"] and "validity.png" in names
    assert all(f.is_file() for f in outcome.files)
    assert outcome.summary == json.loads((out / "summary.json").read_text())

    config.limit = 1  # the first problem: its row is on disk already
    again = run_benchmark(config, progress=False)
    assert (again.ran, again.skipped) == (0, 1)
    (builtin,) = again.summary["solvers"]
    assert builtin["problems"] == 1 and again.summary["config"]["problems"] == 1
    assert len((out / "results.jsonl").read_text().splitlines()) == 2  # nothing dropped from the file


@pytest.mark.skipif("probe" in available_planners(), reason="probe can run here")
def test_a_baseline_that_cannot_run_here_is_refused(split, tmp_path):
    config = BenchConfig(data=split, out=tmp_path / "out", baselines=("probe",))
    with pytest.raises(GideonError, match="baseline planner 'probe' cannot run here: "):
        run_benchmark(config, progress=False)
    assert not (tmp_path / "out").exists()


def test_a_refused_run_leaves_nothing_that_refuses_the_next(split, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["bench", "--data", str(split), "--modes", "none", "--out", str(out), "--quiet"]
    assert main([*argv, "--baselines", "builtin,builtin"]) == 2
    assert "two solvers have the same name: builtin, builtin" in capsys.readouterr().err
    assert main([*argv, "--baselines", "builtin", "--time-limit", "20"]) == 0, capsys.readouterr().err
