"""``gideon-cd pipeline``: the command line over the dataset pipeline, its summary on stdout, its checks.

Quotas, planner failures, resume after ``kill -9``, ``--add`` and leakage are checked on
:func:`gideon_cd.data.pipeline.run_pipeline` itself in ``tests/data/test_pipeline.py``.
"""

from __future__ import annotations

import json
import shutil

import pytest

from gideon_cd.cli import main

# blocksworld's first generated problems solve in milliseconds with the builtin planner
ARGV = ["pipeline", "blocksworld", "--total", "3", "--split", "0.34,0.33,0.33", "--planner", "builtin"]
ARGV += ["--workers", "1", "--quiet"]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("pipeline") / "data"
    assert main([*ARGV, "--out", str(out)]) == 0
    return out


def test_the_summary_on_stdout_is_the_manifests_splits_and_counts(tmp_path, capsys):
    out = tmp_path / "data"
    assert main([*ARGV, "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    manifest = json.loads((out / "manifest.json").read_text())
    assert printed == {"splits": manifest["splits"], "counts": manifest["counts"]}
    assert printed["splits"] == {"train": 1, "val": 1, "test": 1}
    assert printed["counts"]["blocksworld"]["used"] == 3 and printed["counts"]["blocksworld"]["failures"] == {}
    for split in ("train", "val", "test"):
        (record,) = json.loads((out / "dataset" / f"{split}.json").read_text())
        assert record["domain"] == "blocksworld" and record["output"].startswith("(")


def test_a_rerun_with_other_settings_is_refused(built, tmp_path, capsys):
    out = tmp_path / "again"
    shutil.copytree(built, out)
    capsys.readouterr()
    before = (out / "manifest.json").read_text()
    assert main([*ARGV, "--seed", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {out / 'manifest.json'}: ") and "seed differ)" in err
    assert (out / "manifest.json").read_text() == before


@pytest.mark.parametrize(
    "argv, message",
    [
        (["blocksworld", "--total", "-1"], "error: --total and --add must be >= 0\n"),
        (["blocksworld", "--add", "-2"], "error: --total and --add must be >= 0\n"),
        (["blocksworld", "--total", "3", "--split", "0.5,0.5"], "--split needs three non-negative fractions"),
        (["blocksworld"], "give --total N, or a quota for every domain (NAME=COUNT)"),
        (["no_such_domain", "--total", "3"], "no_such_domain"),
    ],
)
def test_bad_input_exits_2_with_one_line_before_any_work(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    assert main(["pipeline", *argv, "--out", str(out), "--quiet"]) == 2
    stdout, err = capsys.readouterr()
    assert stdout == "" and err.startswith("error: ") and message in err and err.count("\n") == 1
    assert not (out / "manifest.json").exists()
