"""``summary.json``'s numbers from hand-made result rows: denominators, valid-only lengths, sizes, VAL, curves."""

from __future__ import annotations

import pytest

from gideon_cd.benchmark.results import ResultRow
from gideon_cd.benchmark.summary import by_size, checkpoint_curve, describe, solver_summary, summarize


def row(problem: str, solver: str, status: str, valid: bool, steps: int, time_s: float, **extra) -> ResultRow:
    kind = "model" if "/" in solver else "planner"
    return ResultRow(problem, extra.pop("domain", "d"), solver, kind, status, valid, steps, time_s, **extra)


def test_describe_skips_missing_values_and_uses_the_population_std():
    assert describe([None, 2, 4, None, 6]) == {
        "n": 3,
        "avg": 4.0,
        "min": 2,
        "max": 6,
        "median": 4.0,
        "std": 1.632993161855452,
    }
    assert describe([]) == {"n": 0, "avg": None, "min": None, "max": None, "median": None, "std": None}
    assert describe([None])["n"] == 0
    assert describe([1, 2])["median"] == 1.5


def test_failures_count_in_every_denominator_and_lengths_are_those_of_valid_plans():
    rows = [
        row("p1", "m/state", "solved", True, 4, 1.0, reference_steps=2, written_steps=6, tokens=40),
        row("p2", "m/state", "solved", False, 9, 2.0, reference_steps=3, tokens=90),  # claimed but rejected
        row("p3", "m/state", "timeout", False, 0, 5.0, reference_steps=None, tokens=None),
        row("p4", "m/state", "solved", True, 6, 3.0, reference_steps=None, tokens=60),
    ]
    for r in rows:
        r.model, r.mode = "m", "state"
    s = solver_summary("m/state", rows)
    assert (s["problems"], s["valid"], s["validity_pct"]) == (4, 2, 50.0)
    assert s["claimed_but_invalid"] == 1
    assert s["statuses"] == {"solved": 3, "timeout": 1} and list(s["statuses"]) == ["solved", "timeout"]
    assert (s["kind"], s["model"], s["mode"]) == ("model", "m", "state")
    assert s["steps"]["n"] == 2 and s["steps"]["avg"] == 5.0  # the rejected 9-step plan is not a length
    assert s["steps_vs_reference"] == describe([2.0])  # only valid rows with a reference
    assert s["written_steps_vs_reference"] == describe([3.0])  # as written: 6 of 2
    assert s["time_s"]["n"] == 4 and s["time_s"]["avg"] == pytest.approx(2.75)  # a timeout costs its time
    assert s["time_s_valid"]["avg"] == 2.0
    assert s["tokens"]["n"] == 3


def test_a_solver_without_rows_is_zero_not_an_error():
    s = solver_summary("none", [])
    assert s["problems"] == 0 and s["validity_pct"] == 0.0 and s["kind"] is None and s["steps"]["n"] == 0


def test_by_size_buckets_each_domain_in_size_order_for_every_solver():
    rows = [
        row("a", "x", "solved", True, 1, 0.1, size=25, domain="d1"),
        row("b", "x", "solved", False, 1, 0.1, size=3, domain="d1"),
        row("c", "x", "solved", True, 1, 0.1, size=7, domain="d1"),
        row("a", "y", "timeout", False, 0, 0.1, size=25, domain="d1"),
        row("e", "x", "solved", True, 1, 0.1, size=None, domain="d2"),  # a row from before sizes were kept
    ]
    sizes = by_size(rows, ["x", "y"])
    assert list(sizes) == ["d1", "d2"]
    assert list(sizes["d1"]) == ["1-5", "6-10", "21-40"]
    assert [[s["solver"] for s in solvers] for solvers in sizes["d1"].values()] == [["x", "y"]] * 3
    assert [(s["valid"], s["problems"]) for s in sizes["d1"]["21-40"]] == [(1, 1), (0, 1)]
    assert [(s["valid"], s["problems"]) for s in sizes["d1"]["1-5"]] == [(0, 1), (0, 0)]
    assert list(sizes["d2"]) == ["?"]


def test_summarize_lists_val_disagreements_and_keeps_the_solver_order():
    rows = [
        row("p1", "b", "solved", True, 2, 0.1, val_valid=True, val_message="Plan valid"),
        row("p2", "b", "solved", True, 2, 0.1, val_valid=False, val_message="Goal not satisfied"),
        row("p1", "a", "solved", False, 2, 0.1),  # VAL not run on it
    ]
    summary = summarize(rows, ["b", "a"], {"val": "/usr/bin/Validate", "models": [], "modes": []})
    assert [s["solver"] for s in summary["solvers"]] == ["b", "a"]
    assert summary["val"] == {
        "used": True,
        "compared": 2,
        "agree": 1,
        "disagreements": [
            {"problem_id": "p2", "solver": "b", "ours": True, "val": False, "val_message": "Goal not satisfied"}
        ],
    }
    assert summary["solvers"][0]["val"] == {"compared": 2, "agree": 1}
    assert list(summary["domains"]) == ["d"] and summary["checkpoints"] == []
    assert summarize(rows, ["b", "a"], {"val": None})["val"]["used"] is False


def test_checkpoint_curve_needs_two_steps_and_runs_in_step_order():
    rows = []
    for label, valid in (("ck-10", [True, True]), ("ck-2", [True, False]), ("final", [False, False])):
        for i, ok in enumerate(valid):
            r = row(f"p{i}", f"{label}/state", "solved" if ok else "invalid", ok, 1, 0.1)
            r.model, r.mode = label, "state"
            rows.append(r)
    models = [{"label": "ck-10", "train_step": 10}, {"label": "ck-2", "train_step": 2}, {"label": "final"}]
    config = {"models": models, "modes": ["state", "free"]}
    assert checkpoint_curve(rows, config) == [
        {"model": "ck-2", "train_step": 2, "mode": "state", "validity_pct": 50.0},
        {"model": "ck-10", "train_step": 10, "mode": "state", "validity_pct": 100.0},
    ]  # no free-mode rows: no free points; the model without a step is not on the curve
    assert checkpoint_curve(rows, {"models": models[:1], "modes": ["state"]}) == []
