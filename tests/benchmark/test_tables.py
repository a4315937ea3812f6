"""``summary.md`` rendered from a real ``summarize()`` of hand-made rows: which sections, which cells."""

from __future__ import annotations

from gideon_cd.benchmark.results import ResultRow
from gideon_cd.benchmark.summary import summarize
from gideon_cd.benchmark.tables import render_markdown, size_table, validity_table

CONFIG = {
    "data_name": "test.json",
    "problems": 2,
    "domains": ["alpha", "beta"],
    "time_limit": 30.0,
    "max_steps": 200,
    "temperature": 0.0,
    "models": [{"label": "m", "train_step": None}],
    "modes": ["state"],
    "baselines": ["builtin"],
    "val": None,
    "command": "gideon-cd bench --data test.json",
}


def rows() -> list[ResultRow]:
    model = dict(kind="model", model="m", mode="state")
    return [
        ResultRow("p1", "alpha", "m/state", status="solved", valid=True, steps=4, time_s=1.5, size=3, **model),
        ResultRow("p2", "beta", "m/state", status="timeout", valid=False, steps=0, time_s=30.0, size=12, **model),
        ResultRow("p1", "alpha", "builtin", "planner", "solved", True, 3, 0.25, reference_steps=3, nodes=17, size=3),
        ResultRow("p2", "beta", "builtin", "planner", "solved", False, 5, 0.5, size=12),
    ]


def test_the_header_says_what_was_run():
    md = render_markdown(summarize(rows(), ["m/state", "builtin"], CONFIG), [])
    assert md.startswith("# Benchmark: test.json\n\n- problems: 2 (alpha, beta)\n")
    assert "- time limit: 30 s per problem and solver; max steps 200, temperature 0" in md
    assert "- models: `m`; modes: state; baselines: builtin" in md
    assert "- VAL: not found on PATH (our validator only)" in md
    assert "- command: `gideon-cd bench --data test.json`" in md
    assert md.endswith("\n") and not md.endswith("\n\n")


def test_validity_outcome_and_state_tables_hold_the_summary_numbers():
    summary = summarize(rows(), ["m/state", "builtin"], CONFIG)
    md = render_markdown(summary, [])
    assert "| m/state | 1/2 | 50.0 | 4.0 | 4 | 4 | 4.0 | – |" in md  # no reference plan: no ratio
    assert "| builtin | 1/2 | 50.0 | 3.0 | 3 | 3 | 3.0 | 1.00 |" in md
    assert "| solver | solved | timeout | solved but invalid |" in md
    assert "| m/state | 1 | 1 | 0 |" in md and "| builtin | 2 | 0 | 1 |" in md
    # states expanded: only the solvers that count them, over their valid plans
    states = md.split("## States expanded (valid plans)")[1].split("## Outcomes")[0]
    assert "| builtin | 1 | 17.000 |" in states and "m/state" not in states
    # two domains: a section of each, at the next heading level
    assert "## Domain `alpha`" in md and "### Validity" in md.split("## Domain `beta`")[1]
    assert "## Agreement with VAL" not in md and "## Figures" not in md


def test_one_domain_has_no_domain_sections_and_figures_are_linked():
    one = [r for r in rows() if r.domain == "alpha"]
    md = render_markdown(summarize(one, ["m/state", "builtin"], CONFIG), ["validity.png", "custom.png"])
    assert "## Domain" not in md
    assert "![Validity per solver and mode](validity.png)" in md and "![custom.png](custom.png)" in md


def test_size_table_has_a_column_per_bucket_with_the_median_length_of_valid_plans():
    sizes = summarize(rows(), ["m/state", "builtin"], CONFIG)["sizes"]
    assert size_table(sizes["alpha"])[:4] == [
        "| solver | 1-5 objects |",
        "|---|---|",
        "| m/state | 1/1 (4.0) |",
        "| builtin | 1/1 (3.0) |",
    ]
    assert "| builtin | 0/1 |" in size_table(sizes["beta"])  # no valid plan: no median
    md = render_markdown(summarize(rows(), ["m/state", "builtin"], CONFIG), [])
    assert "## Validity by problem size" in md and "### `alpha`" in md and "### `beta`" in md


def test_val_disagreements_and_the_training_curve_get_their_tables():
    checked = rows()
    checked[2].val_valid, checked[2].val_message = False, "Plan failed to execute"
    checked[3].val_valid, checked[3].val_message = False, "Goal not satisfied"
    summary = summarize(checked, ["m/state", "builtin"], {**CONFIG, "val": "/opt/val/Validate"})
    summary["checkpoints"] = [
        {"model": "ck-2", "train_step": 2, "mode": "state", "validity_pct": 25.0},
        {"model": "ck-8", "train_step": 8, "mode": "state", "validity_pct": 75.0},
    ]
    md = render_markdown(summary, [])
    assert "- VAL: /opt/val/Validate" in md
    assert "VAL gave a verdict on 2 plans and agreed with ours on 1." in md
    assert "| p1 | builtin | True | False | Plan failed to execute |" in md
    assert "| p2 | builtin" not in md  # VAL agreed there
    assert "| model | step | state valid % |" in md and "| ck-2 | 2 | 25.0 |" in md and "| ck-8 | 8 | 75.0 |" in md


def test_validity_table_is_a_markdown_table_ending_in_a_blank_line():
    table = validity_table(summarize(rows(), ["builtin"], CONFIG)["solvers"])
    assert table[1] == "|---|---|---|---|---|---|---|---|" and table[-1] == ""
    assert len(table) == 4
