"""The benchmark end to end on real pieces: a tiny Alpaca split from the bundled examples,
a tiny random-weight Qwen2 model saved to disk, the builtin planner; plus the accounting rules,
resume, bad input and the VAL adapter (with a small fake ``Validate`` script, since VAL itself
is not installed here: it only checks that the adapter reads VAL's verdicts)."""

from __future__ import annotations

import gc
import json
import os
import stat
import weakref
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gideon_cd.benchmark import BenchConfig, ModelSpec, RunSettings, expand_models, load_split, run_benchmark
from gideon_cd.benchmark.results import ResultsLog
from gideon_cd.benchmark.solvers import score_plan
from gideon_cd.benchmark.val import parse_val_output
from gideon_cd.cli import main
from gideon_cd.pddl.plan_text import format_plan, read_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.resources import domain_path
from tests.helpers.tiny_models import save_tiny

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


JOINT_BAR = ("joint_bar", "joint_bar_25")


def write_split(path: Path, per_domain: int = 2, domains: tuple[str, ...] = JOINT_BAR) -> Path:
    """An Alpaca split (as the pipeline writes it) from the example problems of ``domains``."""
    records = []
    for name in domains:
        domain = domain_path(name)
        for problem in sorted(domain.parent.glob("examples/*.pddl"))[:per_domain]:
            plan = read_plan(problem.with_suffix(".plan"))
            records.append(
                {
                    "instruction": domain.read_text(),
                    "input": problem.read_text(),
                    "output": "".join(f"{a}\n" for a in plan.actions),
                    "domain": name,
                    "id": f"{name}-{problem.stem}",
                }
            )
    path.write_text(json.dumps(records, indent=1))
    return path


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory) -> Path:
    return save_tiny(tmp_path_factory.mktemp("model") / "tiny")


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory, tiny_model):
    """One CLI run over 2 problems (one per joint-bar domain): the tiny model in free and state mode, and builtin."""
    root = tmp_path_factory.mktemp("bench")
    data = write_split(root / "test.json", per_domain=1)
    out = root / "out"
    argv = ["bench", "--data", str(data), "--model", str(tiny_model), "--modes", "free,state"]
    argv += ["--baselines", "builtin", "--time-limit", "30", "--max-steps", "3", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    return data, out, argv


def read_rows(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]


def test_results_have_one_line_per_problem_and_solver(bench_run):
    data, out, _ = bench_run
    rows = read_rows(out)
    problems = {r["id"] for r in json.loads(data.read_text())}
    solvers = {"tiny/free", "tiny/state", "builtin"}
    assert sorted((r["problem_id"], r["solver"]) for r in rows) == sorted((p, s) for p in problems for s in solvers)
    for row in rows:
        for key in ("domain", "status", "valid", "steps", "time_s", "first_action_s", "tokens"):
            assert key in row
        assert row["time_s"] >= (row["solver_time_s"] or 0.0)  # the benchmark's clock runs around the solver's
        if row["kind"] == "model":
            assert row["tokens"] is not None and row["mode"] in ("free", "state")
        if row["valid"]:
            assert row["status"] == "solved" and row["goal_reached"] and row["steps"] == row["executable_steps"]
    builtin = [r for r in rows if r["solver"] == "builtin"]
    assert all(r["valid"] for r in builtin), [r["message"] for r in builtin]
    # The random model cannot finish these plans in 3 steps: every run is an honest failure.
    assert not any(r["valid"] for r in rows if r["kind"] == "model")
    for row in rows:
        assert row["text"] is None or (row["kind"] == "model" and row["text"] != row["plan"])
    state = [r for r in rows if r["solver"] == "tiny/state"]
    assert all(r["executable_steps"] == r["steps"] for r in state)  # the state mask only allows applicable actions


def test_summary_keeps_failures_in_the_denominators(bench_run):
    _, out, _ = bench_run
    rows = read_rows(out)
    summary = json.loads((out / "summary.json").read_text())
    by_name = {s["solver"]: s for s in summary["solvers"]}
    assert list(by_name) == ["tiny/free", "tiny/state", "builtin"]
    for name, s in by_name.items():
        mine = [r for r in rows if r["solver"] == name]
        assert s["problems"] == len(mine) == 2
        assert s["valid"] == sum(r["valid"] for r in mine)
        assert s["validity_pct"] == pytest.approx(100.0 * s["valid"] / 2)
        assert sum(s["statuses"].values()) == 2
        assert s["time_s"]["n"] == 2
    builtin_steps = sorted(r["steps"] for r in rows if r["solver"] == "builtin")
    assert by_name["builtin"]["steps"]["min"] == builtin_steps[0]
    assert by_name["builtin"]["steps"]["max"] == builtin_steps[-1]
    assert by_name["tiny/state"]["steps"]["n"] == 0  # no valid plan, no plan length
    ratios = [r["steps"] / r["reference_steps"] for r in rows if r["solver"] == "builtin"]
    assert by_name["builtin"]["steps_vs_reference"]["avg"] == pytest.approx(sum(ratios) / len(ratios))
    assert set(summary["domains"]) == {"joint_bar", "joint_bar_25"}
    assert all(s["problems"] == 1 for solvers in summary["domains"].values() for s in solvers)


def test_summary_markdown_has_the_papers_tables(bench_run):
    _, out, _ = bench_run
    md = (out / "summary.md").read_text()
    assert "| solver | valid | valid % | steps avg | steps min | steps max | steps median | steps / reference |" in md
    assert "| solver | n | avg | min | max | median | std |" in md
    assert "| builtin | 2/2 | 100.0 |" in md
    assert "| tiny/state | 0/2 | 0.0 |" in md
    assert "## Domain `joint_bar`" in md and "## Domain `joint_bar_25`" in md
    assert "| builtin | 1/1 | 100.0 |" in md


def test_plots_are_png_files(bench_run):
    import matplotlib.image

    _, out, _ = bench_run
    for name in ("validity.png", "times.png", "first_action.png"):
        path = out / name
        assert path.read_bytes()[:8] == PNG_MAGIC
        assert matplotlib.image.imread(path).shape[0] > 50
        assert f"]({name})" in (out / "summary.md").read_text()
    assert not (out / "validity_vs_steps.png").exists()  # one model: no training curve


def test_drawing_leaves_matplotlib_as_the_caller_set_it(bench_run, tmp_path):
    """No backend switch and no pyplot figures: the plots use Figure + FigureCanvasAgg only."""
    import matplotlib
    import matplotlib.pyplot as plt

    from gideon_cd.benchmark.plots import draw_all

    _, out, _ = bench_run
    summary = json.loads((out / "summary.json").read_text())
    rows = list(ResultsLog(out / "results.jsonl").rows.values())
    solvers = [s["solver"] for s in summary["solvers"]]
    before = matplotlib.get_backend()
    matplotlib.use("svg")  # the caller's choice
    try:
        figures = plt.get_fignums()
        written = draw_all(summary, rows, solvers, tmp_path)
        assert matplotlib.get_backend() == "svg" and plt.get_fignums() == figures
    finally:
        matplotlib.use(before)
    assert written and all((tmp_path / name).read_bytes()[:8] == PNG_MAGIC for name in written)


def test_resume_skips_finished_lines_and_redoes_a_truncated_one(bench_run, capsys):
    _, out, argv = bench_run
    results = out / "results.jsonl"
    before = results.read_text().splitlines()
    capsys.readouterr()
    assert main(argv) == 0
    assert "0 runs done, 6 already" in capsys.readouterr().out
    assert results.read_text().splitlines() == before
    # A kill in the middle of writing the last line leaves half a line: it is cut and its run redone.
    last = before[-1]
    results.write_text("\n".join(before[:-1]) + "\n" + last[: len(last) // 2])
    assert main(argv) == 0
    assert "1 runs done, 5 already" in capsys.readouterr().out
    after = [json.loads(line) for line in results.read_text().splitlines()]
    assert len(after) == 6
    redone, cut = after[-1], json.loads(last)
    assert (redone["problem_id"], redone["solver"]) == (cut["problem_id"], cut["solver"])


def test_resume_refuses_other_settings(bench_run, capsys):
    _, out, argv = bench_run
    changed = [a if a != "30" else "31" for a in argv]
    assert main(changed) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "time_limit=30.0" in err and err.count("\n") == 1


def test_resume_refuses_a_model_retrained_into_the_same_folder(tiny_model, tmp_path, capsys):
    """Rows are kept by model label; new weights under the same folder must not inherit the old model's rows."""
    import shutil

    model = tmp_path / "models" / "tiny"
    shutil.copytree(tiny_model, model)
    data, out = write_split(tmp_path / "test.json", per_domain=1), tmp_path / "out"
    argv = ["bench", "--data", str(data), "--model", str(model), "--modes", "state", "--max-steps", "3"]
    argv += ["--baselines", "builtin", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    rows = (out / "results.jsonl").read_text()
    weights = model / "model.safetensors"
    weights.write_bytes(weights.read_bytes() + b" ")  # any change to the weights is another model
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "'tiny'" in err and "weights have changed" in err and err.count("\n") == 1
    assert (out / "results.jsonl").read_text() == rows


def swapped_plan(problem):
    """The example plan with two steps swapped: applying all effects blindly still reaches the goal."""
    sim = Simulator(problem.task)
    plan = read_plan(domain_path(problem.domain).parent / "examples" / "problem_00001.plan").actions
    bad = plan[:]
    bad[0], bad[1] = bad[1], bad[0]
    state = sim.initial_state
    for action in bad:
        state = sim.apply(state, action, check=False)
    assert sim.goal_reached(state)
    return bad


def test_a_plan_through_an_inapplicable_action_is_invalid(tmp_path):
    from gideon_cd.planners.base import Planner, PlannerResult

    data = write_split(tmp_path / "test.json", per_domain=1)
    problem = load_split(data)[0]
    bad = swapped_plan(problem)
    report = score_plan(problem, bad)
    assert not report.valid and report.failure.step == 1

    class LyingPlanner(Planner):
        """Claims 'solved' for the swapped plan, as a buggy planner or a free-running model might."""

        name = "liar"

        def solve(self, domain, problem=None, time_limit=60.0, memory_limit_mb=2048):
            return PlannerResult("solved", bad, 0.01, "")

        def _plan(self, task, time_limit, memory_limit_mb, stats):
            raise AssertionError("not used")

    config = BenchConfig(data=data, out=tmp_path / "out", baselines=(LyingPlanner(),), limit=1)
    outcome = run_benchmark(config, progress=False)
    (row,) = ResultsLog(tmp_path / "out" / "results.jsonl").rows.values()
    assert row.status == "solved" and not row.valid and not row.goal_reached
    assert row.failure.startswith("step 1 ")
    (summary,) = outcome.summary["solvers"]
    assert summary["valid"] == 0 and summary["claimed_but_invalid"] == 1 and summary["problems"] == 1


def test_solved_after_the_time_limit_is_a_timeout(tmp_path):
    from gideon_cd.planners import get_planner

    data = write_split(tmp_path / "test.json", per_domain=1)
    settings = RunSettings(time_limit=1e-6)
    config = BenchConfig(data=data, out=tmp_path / "out", baselines=(get_planner("builtin"),), settings=settings)
    outcome = run_benchmark(config, progress=False)
    rows = list(ResultsLog(tmp_path / "out" / "results.jsonl").rows.values())
    assert rows and all(r.status == "timeout" and not r.valid for r in rows)
    assert outcome.summary["solvers"][0]["validity_pct"] == 0.0


@pytest.mark.parametrize(
    "content, expected",
    [
        (None, "test split not found"),
        ('[{"instruction": "x",\n  "input": }]', "test.json:2:12: not JSON"),
        ('{"a": 1}', "at $: a split is a JSON array"),
        ('[{"instruction": "x", "input": "y"}]', "at $[0].output: record lacks 'output'"),
        ('[{"instruction": "x", "input": 3, "output": ""}]', "at $[0].input: must be a string"),
        ('[{"instruction": "(define", "input": "(define", "output": ""}]', "at $[0]: cannot load the record's PDDL"),
        ('[{"instruction": "domain.pddl", "input": "(x)", "output": ""}]', "at $[0].instruction: not PDDL text"),
    ],
)
def test_bad_data_is_one_line_and_exit_2(tmp_path, capsys, content, expected):
    data = tmp_path / "test.json"
    if content is not None:
        data.write_text(content)
    assert main(["bench", "--data", str(data), "--baselines", "builtin", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and expected in err and err.count("\n") == 1
    assert not (tmp_path / "o" / "results.jsonl").exists()


def test_val_output_is_read_as_a_verdict():
    ok = "Checking plan: plan.txt\nPlan executed successfully - checking goal\nPlan valid\nFinal value: 15\n"
    failed = "Plan failed because of unsatisfied precondition in:\n(take a b)\nPlan failed to execute\n"
    goal = "Plan executed successfully - checking goal\nGoal not satisfied\nPlan invalid\n"
    assert parse_val_output(ok).valid is True
    assert parse_val_output(failed).valid is False and "failed" in parse_val_output(failed).message
    assert parse_val_output(goal).valid is False
    assert parse_val_output("Segmentation fault").valid is None


def test_val_agreement_is_reported(tmp_path, monkeypatch):
    """A fake ``Validate`` that rejects every plan: the adapter must record a disagreement per plan."""
    from gideon_cd.benchmark.val import find_validate
    from gideon_cd.planners import get_planner

    fake = tmp_path / "bin" / "Validate"
    fake.parent.mkdir()
    fake.write_text("#!/bin/sh\necho 'Plan executed successfully - checking goal'\necho 'Goal not satisfied'\n")
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("PATH", f"{fake.parent}{os.pathsep}{os.environ['PATH']}")
    assert find_validate() == str(fake)
    data = write_split(tmp_path / "test.json", per_domain=1)
    settings = RunSettings(validate_exe=find_validate())
    config = BenchConfig(data=data, out=tmp_path / "out", baselines=(get_planner("builtin"),), settings=settings)
    summary = run_benchmark(config, progress=False).summary
    assert summary["val"]["compared"] == 2 and summary["val"]["agree"] == 0
    assert {d["ours"] for d in summary["val"]["disagreements"]} == {True}
    assert "## Agreement with VAL" in (tmp_path / "out" / "summary.md").read_text()


def test_checkpoint_folder_gives_a_training_curve(tmp_path, tiny_model):
    from gideon_cd.lm.loading import load_model

    runs = tmp_path / "run"
    runs.mkdir()
    for step in (10, 2):
        (runs / f"checkpoint-{step}").symlink_to(tiny_model, target_is_directory=True)
    specs = expand_models([str(runs)])
    assert [(s.label, s.train_step) for s in specs] == [("checkpoint-2", 2), ("checkpoint-10", 10)]
    data = write_split(tmp_path / "test.json", per_domain=1)
    config = BenchConfig(
        data=data, out=tmp_path / "out", models=specs, modes=("state",), settings=RunSettings(max_steps=2), limit=1
    )
    calls, models = [], []

    def counting_load(spec, device):
        if models:
            gc.collect()
            assert all(ref() is None for ref in models), "the previous checkpoint is still in memory"
        calls.append(spec.label)
        loaded = load_model(spec.source, device=device)
        models.append(weakref.ref(loaded.model))
        return loaded

    summary = run_benchmark(config, progress=False, load=counting_load).summary
    assert calls == ["checkpoint-2", "checkpoint-10"]  # each model once, in step order
    gc.collect()
    assert all(ref() is None for ref in models)  # the last one was released too
    assert [(p["train_step"], p["mode"]) for p in summary["checkpoints"]] == [(2, "state"), (10, "state")]
    assert (tmp_path / "out" / "validity_vs_steps.png").read_bytes()[:8] == PNG_MAGIC
    assert "## Validity against training steps" in (tmp_path / "out" / "summary.md").read_text()
    assert run_benchmark(config, progress=False, load=counting_load).ran == 0
    assert len(calls) == 2  # all runs done: no model is loaded again


def test_model_specs_labels_and_steps(tmp_path):
    assert expand_models(None) == [ModelSpec(None, "default")]
    a, b = tmp_path / "a" / "final", tmp_path / "b" / "final"
    for folder in (a, b):
        folder.mkdir(parents=True)
        (folder / "config.json").write_text("{}")
    (b / "trainer_state.json").write_text('{"global_step": 42}')
    specs = expand_models([str(a), str(b), "org/hub-model"])
    assert [s.label for s in specs] == ["a/final", "b/final", "org/hub-model"]
    assert [s.train_step for s in specs] == [None, 42, None]


def test_free_text_with_a_line_that_is_no_action_is_invalid(tmp_path):
    """plan() skips lines that are not actions; the benchmark reads the text strictly, as VAL would."""
    from gideon_cd.benchmark.results import ResultRow
    from gideon_cd.benchmark.solvers import finish_row, model_plan
    from gideon_cd.lm.planning import PlanResult

    problem = load_split(write_split(tmp_path / "test.json", per_domain=1))[0]
    plan = read_plan(domain_path(problem.domain).parent / "examples" / "problem_00001.plan").actions
    text = "".join(f"{a}\n" for a in plan[:3]) + "the next step is\n" + "".join(f"{a}\n" for a in plan[3:])
    lenient = PlanResult(plan, "solved", score_plan(problem, plan), 99, 0.1, 1.0, mode="free", text=text)
    actions, error = model_plan(lenient)
    assert actions == plan and error.startswith("line 4: not a plan")
    row = finish_row(
        ResultRow(problem.id, problem.domain, "m/free", "model", "solved", False, 0, 1.0),
        problem,
        actions,
        RunSettings(),
        error,
    )
    assert row.goal_reached and not row.valid and row.failure == error
    clean = PlanResult(plan, "solved", score_plan(problem, plan), 99, 0.1, 1.0, mode="free", text=format_plan(plan))
    assert model_plan(clean) == (plan, None)
    cut = PlanResult(plan, "solved", score_plan(problem, plan), 99, 0.1, 1.0, mode="free", text=clean.text + "(mo")
    assert model_plan(cut) == (plan, "unfinished last line '(mo'")


@given(
    count=st.integers(min_value=1, max_value=6),
    cut=st.floats(min_value=0.0, max_value=1.0),
    text=st.text(max_size=30),
)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_results_log_keeps_exactly_the_complete_lines(tmp_path, count, cut, text):
    """Wherever a kill cuts the file, reopening keeps the complete lines and cuts the rest off the disk."""
    from gideon_cd.benchmark.results import ResultRow

    path = tmp_path / f"r{count}-{cut}.jsonl"
    path.unlink(missing_ok=True)
    log = ResultsLog(path)
    rows = [ResultRow(f"p{i}", "d", "s", "planner", "solved", True, i, 0.5, message=text) for i in range(count)]
    for row in rows:
        log.append(row)
    data = path.read_bytes()
    size = int(cut * len(data))
    path.write_bytes(data[:size])
    complete = data[:size].count(b"\n")
    again = ResultsLog(path)
    assert [r.problem_id for r in again.rows.values()] == [r.problem_id for r in rows[:complete]]
    assert again.dropped_partial_line == (size > 0 and not data[:size].endswith(b"\n"))
    assert path.read_bytes() == b"".join(line + b"\n" for line in data.split(b"\n")[:complete])
    again.append(rows[-1])
    assert ResultsLog(path).rows[rows[-1].key] == rows[-1]


def test_size_buckets_are_fixed_and_ordered() -> None:
    from gideon_cd.benchmark.summary import size_bucket

    assert [size_bucket(n) for n in (1, 5, 6, 10, 11, 20, 21, 160, 161, 999)] == [
        "1-5", "1-5", "6-10", "6-10", "11-20", "11-20", "21-40", "81-160", "161+", "161+",
    ]  # fmt: skip
    assert size_bucket(None) == "?"


def test_validity_by_size_table_and_plot(tmp_path):
    """Blocksworld examples of two sizes: the summary splits them by size, for every solver."""
    from gideon_cd.benchmark.summary import size_bucket

    data = write_split(tmp_path / "test.json", per_domain=3, domains=("blocksworld",))
    out = tmp_path / "out"
    argv = ["bench", "--data", str(data), "--modes", "none", "--baselines", "builtin,random"]
    assert main([*argv, "--time-limit", "20", "--out", str(out), "--quiet"]) == 0
    rows = read_rows(out)
    expected = {}
    for row in rows:
        if row["solver"] == "builtin":
            expected[size_bucket(row["size"])] = expected.get(size_bucket(row["size"]), 0) + 1
    buckets = json.loads((out / "summary.json").read_text())["sizes"]["blocksworld"]
    assert len(buckets) >= 2, "the examples have 4 to 10 blocks"
    assert {b: [s["problems"] for s in solvers] for b, solvers in buckets.items()} == {
        b: [n, n] for b, n in expected.items()
    }
    md = (out / "summary.md").read_text()
    assert "## Validity by problem size" in md and "| random |" in md
    assert (out / "validity_by_size.png").stat().st_size > 0


def test_rows_record_states_expanded_where_the_solver_counts_them(bench_run):
    _, out, _ = bench_run
    rows = read_rows(out)
    assert all(r["nodes"] and r["nodes"] > 0 for r in rows if r["solver"] == "builtin")
    assert all(r["nodes"] is None for r in rows if r["mode"] in ("free", "state"))  # generation counts no states
    md = (out / "summary.md").read_text()
    assert "States expanded (valid plans)" in md and "| builtin |" in md


def test_fast_downward_reports_its_expansions():
    from gideon_cd.planners import get_planner

    domain = domain_path("blocksworld")
    result = get_planner("fast-downward").solve(
        domain, domain.parent / "examples" / "problem_00002.pddl", time_limit=60
    )
    assert result.solved and result.stats["expanded"] >= 1


def test_batched_model_runs_and_workers_give_the_rows_of_one_at_a_time(tmp_path, tiny_model):
    data = write_split(tmp_path / "test.json", per_domain=2)
    argv = ["bench", "--data", str(data), "--model", str(tiny_model), "--modes", "free,state", "--baselines", "none"]
    argv += ["--max-steps", "3", "--quiet"]
    rows = {}
    # one at a time, batched (a full batch and a part), in two workers: state mode only there (on the lite
    # runtime, as plan() runs it), as each mode starts its own workers (free mode's import transformers, about
    # 8 s each) and tests/lm/test_workers.py checks the modes in workers
    for size, workers, modes in ((1, 1, "free,state"), (3, 1, "free,state"), (3, 2, "state")):
        out = tmp_path / f"batch-{size}-{workers}"
        options = ["--batch-size", str(size), "--workers", str(workers), "--out", str(out)]
        assert main([*argv[:6], modes, *argv[7:], *options]) == 0
        run = json.loads((out / "run.json").read_text())
        assert (run["batch_size"], run["workers"], ",".join(run["modes"])) == (size, workers, modes)
        rows[size, workers] = {(r["problem_id"], r["solver"]): r for r in read_rows(out)}
    alone = rows[1, 1]
    assert len(alone) == 8
    assert rows[3, 1].keys() == alone.keys() and rows[3, 2].keys() == {k for k in alone if k[1] == "tiny/state"}
    for together in (rows[3, 1], rows[3, 2]):
        for key, row in together.items():
            for field in ("plan", "status", "valid", "tokens", "steps"):
                assert row[field] == alone[key][field], (key, field)
    assert main([*argv, "--batch-size", "0", "--out", str(tmp_path / "zero")]) == 2
    assert main([*argv, "--workers", "0", "--out", str(tmp_path / "zero")]) == 2


def test_each_mode_plans_on_the_runtime_plan_picks_for_it(tmp_path, tiny_model):
    """Greedy state and search mode on the lite runtime, free mode on transformers (one model for the modes that
    need it), and a caller's own loading for every mode."""
    from gideon_cd.benchmark.runner import _mode_model
    from gideon_cd.lm.loading import is_lite, runs_on_lite

    assert runs_on_lite(tiny_model, "state")
    config = BenchConfig(data=tmp_path / "test.json", out=tmp_path / "out", models=[ModelSpec(tiny_model, "tiny")])
    held: list = []
    runtimes = {mode: is_lite(_mode_model(config.models[0], mode, config, None, held)) for mode in ("state", "search")}
    free, grammar = (_mode_model(config.models[0], mode, config, None, held) for mode in ("free", "grammar"))
    assert runtimes == {"state": True, "search": True} and not is_lite(free) and grammar is free
    own, calls = [], []

    def load(spec, device):
        calls.append(spec.label)
        return "the caller's"

    spec = config.models[0]
    assert [_mode_model(spec, mode, config, load, own) for mode in ("state", "free")] == ["the caller's"] * 2
    assert calls == ["tiny"]  # loaded once for both modes


def test_search_and_search_anytime_are_two_solvers_of_one_run(tmp_path, tiny_model, capsys):
    """``--modes search,search+anytime``: plain search and anytime search side by side, each row telling which."""
    data = write_split(tmp_path / "test.json", per_domain=1)
    out = tmp_path / "out"
    argv = ["bench", "--data", str(data), "--model", str(tiny_model), "--modes", "search,search+anytime"]
    argv += ["--baselines", "none", "--time-limit", "2", "--max-steps", "3", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    rows = {(r["problem_id"], r["solver"]): r for r in read_rows(out)}
    assert {s for _, s in rows} == {"tiny/search", "tiny/search+anytime"}
    for (problem, solver), row in rows.items():
        assert row["mode"] == solver.split("/")[1] and row["nodes"] is not None
        plain = rows[(problem, "tiny/search")]
        if plain["valid"]:  # anytime's first plan is plain search's, and it only goes shorter
            assert row["valid"] and row["steps"] <= plain["steps"]
    assert json.loads((out / "run.json").read_text())["modes"] == ["search", "search+anytime"]
    assert "tiny/search+anytime" in (out / "summary.md").read_text()
    capsys.readouterr()
    assert main([*argv[:6], "search+forever", *argv[7:]]) == 2
    assert "unknown benchmark mode 'search+forever'" in capsys.readouterr().err


TOWER = """(define (problem rebuild) (:domain blocksworld) (:objects b1 b2 b3 b4 b5 b6)
  (:init (handempty) (ontable b1) (on b5 b1) (clear b5) (ontable b2) (on b6 b2) (on b3 b6) (on b4 b3) (clear b4))
  (:goal (and (on b4 b3) (on b1 b4) (on b2 b1) (on b5 b2))))"""


@pytest.mark.parametrize("shorten", [True, False])
def test_rows_score_the_plan_plan_returns_and_keep_its_length_as_written(tmp_path, shorten):
    """The bundled model's plan of a tower holds a detour: scored shortened as plan() returns it, or as written."""
    record = {"instruction": domain_path("blocksworld").read_text(), "input": TOWER, "output": "", "id": "tower"}
    data = tmp_path / "test.json"
    data.write_text(json.dumps([{**record, "domain": "blocksworld"}]))
    argv = ["bench", "--data", str(data), "--modes", "state", "--baselines", "random-helpful", "--max-steps", "300"]
    argv += ["--out", str(tmp_path / "out"), "--quiet", "--no-val", *([] if shorten else ["--no-shorten"])]
    assert main(argv) == 0
    rows = {r["solver"]: r for r in read_rows(tmp_path / "out")}
    model = next(r for r in rows.values() if r["kind"] == "model")
    for row in (model, rows["random-helpful"]):
        assert row["valid"] and (row["steps"] < row["written_steps"]) == shorten, row["solver"]
        assert row["steps"] == len(row["plan"].splitlines())
    written = (model["text"] or model["plan"]).count("\n")  # text: as written
    assert model["written_steps"] == written and (written > model["steps"]) == shorten
