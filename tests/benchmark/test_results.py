"""``results.jsonl``: rows read back by key, the last line for a key wins, and edited files are refused.

How a kill's torn last line is cut is checked for every cut point in ``test_bench.py``
(``test_results_log_keeps_exactly_the_complete_lines``).
"""

from __future__ import annotations

import json
from dataclasses import asdict

import pytest

from gideon_cd.benchmark.results import ResultRow, ResultsLog
from gideon_cd.errors import GideonError


def row(problem: str, solver: str = "builtin", **extra) -> ResultRow:
    return ResultRow(problem, "blocksworld", solver, "planner", "solved", True, 3, 0.5, **extra)


def test_rows_come_back_equal_and_keyed_by_problem_and_solver(tmp_path):
    path = tmp_path / "results.jsonl"
    log = ResultsLog(path)
    assert log.rows == {} and not path.exists() and not log.dropped_partial_line
    first = row("p1", nodes=12, size=4, plan="(pick-up a)\n", text="(pick-up a)\nthen\n")
    log.append(first)
    log.append(row("p1", solver="m/state", mode="state", tokens=30))
    assert ("p1", "builtin") in log and ("p1", "fd") not in log
    again = ResultsLog(path)
    assert again.rows[first.key] == first and list(again.rows) == [("p1", "builtin"), ("p1", "m/state")]
    assert len(path.read_text().splitlines()) == 2


def test_a_later_line_for_the_same_key_replaces_the_earlier_one(tmp_path):
    path = tmp_path / "results.jsonl"
    log = ResultsLog(path)
    log.append(row("p1", message="first"))
    log.append(row("p1", message="second"))
    assert [r.message for r in ResultsLog(path).rows.values()] == ["second"]


def test_unknown_fields_of_a_newer_writer_are_ignored(tmp_path):
    path = tmp_path / "results.jsonl"
    data = {**asdict(row("p1")), "added_later": 1}
    path.write_text(json.dumps(data) + "\n")
    assert ResultsLog(path).rows[("p1", "builtin")] == row("p1")


@pytest.mark.parametrize(
    "line, message",
    [
        ("not json", "not a JSON line"),
        ('{"problem_id": "p2"}', "not a results line"),
        (json.dumps({**asdict(row("p2")), "solver": ["a", "list"]}), "not a results line"),
    ],
)
def test_a_complete_bad_line_is_an_error_at_its_line(tmp_path, line, message):
    path = tmp_path / "results.jsonl"
    ResultsLog(path).append(row("p1"))
    with path.open("a") as handle:
        handle.write(line + "\n")
    before = path.read_bytes()
    with pytest.raises(GideonError) as err:
        ResultsLog(path)
    assert err.value.file == str(path) and err.value.line == 2 and message in err.value.message
    assert path.read_bytes() == before  # nothing cut: the file is someone else's to fix


@pytest.mark.parametrize("line", ["[1]", '"row"', "3"])
def test_a_results_line_that_is_no_object_is_bad_input_not_a_crash(tmp_path, line):
    path = tmp_path / "results.jsonl"
    path.write_text(line + "\n")
    with pytest.raises(GideonError) as err:
        ResultsLog(path)
    assert err.value.file == str(path) and err.value.line == 1 and "not a results line" in err.value.message
    assert str(err.value).startswith(f"{path}:1: not a results line")
