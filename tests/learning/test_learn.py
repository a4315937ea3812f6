"""``gideon-cd learn`` end to end on a small hand-written domain: a run stopped by its budget, the rerun that
continues it, the model folder and its card, and plans of a fresh problem through ``plan()`` and ``gideon-cd plan``."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import gideon_cd
from gideon_cd.cli import main
from gideon_cd.learning import LearnOptions
from gideon_cd.learning.training import calibrate, remove_torn_checkpoints

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "tests" / "fixtures" / "learning"
DOMAIN = FIXTURES / "domain.pddl"
EXAMPLES = [FIXTURES / f"p{i}.pddl" for i in (1, 2, 3)]
SMALL = ["--problems", "24", "--base", "tiny", "--max-steps", "20", "--evaluate", "2", "--quiet"]

FRESH = """\
(define (problem porter-fresh)
  (:domain porter)
  (:objects hall1 hall2 hall3 hall4 hall5 - room box1 box2 - parcel)
  (:init (robot-at hall3) (free) (at box1 hall5) (at box2 hall1)
         (link hall1 hall2) (link hall2 hall1) (link hall2 hall3) (link hall3 hall2)
         (link hall3 hall4) (link hall4 hall3) (link hall4 hall5) (link hall5 hall4))
  (:goal (and (at box1 hall1) (at box2 hall5))))
"""


def journal(model: Path) -> list[dict]:
    return [json.loads(line) for line in (model / "learning" / "journal.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def learned(tmp_path_factory) -> tuple[Path, list[dict], list[int]]:
    """A model folder learned in two runs: the first stopped by its budget after one example, the second
    continuing it; the journal after the first run, and both exit codes."""
    model = tmp_path_factory.mktemp("learn") / "dk"
    command = ["learn", str(DOMAIN), *map(str, EXAMPLES), "--out", str(model), *SMALL]
    first = main([*command, "--budget", "0.000001"])
    after_first = journal(model)
    second = main([*command, "--budget", "10"])  # an upper bound: the run ends when its work is done
    return model, after_first, [first, second]


@pytest.mark.slow
def test_a_run_stopped_by_its_budget_is_continued_by_the_rerun_and_nothing_is_done_twice(learned):
    model, after_first, codes = learned
    assert codes == [1, 0]
    assert [e["event"] for e in after_first] == ["run", "example", "stopped"]
    assert {k: v for k, v in after_first[-1].items() if k != "time"} == {
        "event": "stopped",
        "stage": "examples",
        "reason": "budget",
    }
    entries = journal(model)
    assert entries[: len(after_first)] == after_first  # the rerun appended, it rewrote nothing
    assert [e["run"] for e in entries if e["event"] == "run"] == [1, 2]
    assert sorted(e["index"] for e in entries if e["event"] == "example") == [0, 1, 2]  # example 1 once
    stages = [e["stage"] for e in entries if e["event"] == "stage"]
    assert stages == ["examples", "problems", "dataset", "training", "evaluation"]
    drawn = [e for e in entries if e["event"] == "problem"]
    assert [e["index"] for e in drawn] == list(range(len(drawn)))
    solved = [e for e in drawn if e["status"] == "solved"]
    assert len(solved) == 24 and len({e["key"] for e in solved}) == 24  # deduplicated


@pytest.mark.slow
def test_the_model_folder_records_its_domain_and_its_card_what_the_run_did(learned):
    model, _, _ = learned
    assert (model / "model.safetensors").is_file() and not (model / "checkpoints").exists()  # done: none kept
    config = json.loads((model / "config.json").read_text())
    assert config["gideon_domains"] == ["porter"]
    assert "porter" in config["gideon_domain_texts"]
    assert config["gideon_prompt_format"] == "ranked-best"
    splits = {
        s: json.loads((model / "learning" / "dataset" / f"{s}.json").read_text()) for s in ("train", "val", "test")
    }
    assert sum(map(len, splits.values())) == 3 + 24
    held_out = {r["id"] for r in splits["val"] + splits["test"]}
    assert held_out and not held_out & {r["id"] for r in splits["train"]}
    card = (model / "README.md").read_text()
    assert "| examples solved | 3 of 3 tried |" in card
    assert "| training steps | 20 |" in card
    assert f"gideon-cd learn {DOMAIN}" in card and "--budget 1e-06" in card and "--budget 10" in card
    stage = next(e for e in journal(model) if e.get("stage") == "dataset")
    assert f"| dataset (train / val / test records) | {stage['train']} / {stage['val']} / {stage['test']} |" in card


@pytest.mark.slow
def test_plan_with_the_learned_model_returns_a_valid_plan_of_a_fresh_problem(learned, tmp_path, capsys):
    model, _, _ = learned
    problem = tmp_path / "fresh.pddl"
    problem.write_text(FRESH)
    result = gideon_cd.plan(str(DOMAIN), str(problem), model=str(model), max_steps=400)
    assert result.status == "solved" and result.report.valid  # a known domain, not refused
    assert main(["plan", str(DOMAIN), str(problem), "--model", str(model), "--max-steps", "400"]) == 0
    assert "solved" in capsys.readouterr().err


@pytest.mark.slow
def test_a_complete_folder_is_not_learned_again_and_other_inputs_are_refused(learned, capsys):
    model, _, _ = learned
    before = journal(model)
    command = ["learn", str(DOMAIN), *map(str, EXAMPLES), "--out", str(model), *SMALL, "--budget", "1"]
    assert main(command) == 0
    after = journal(model)
    assert after[: len(before)] == before and [e["event"] for e in after[len(before) :]] == ["run"]
    assert main([*command, "--seed", "5"]) == 2
    assert "learned with another seed" in capsys.readouterr().err


@pytest.mark.slow
def test_the_ipc_plan_script_writes_the_plan_file_only_when_solved(learned, tmp_path):
    model, _, _ = learned
    problem = tmp_path / "fresh.pddl"
    problem.write_text(FRESH)
    plan = tmp_path / "fresh.plan"
    script = ROOT / "bench" / "ipc" / "plan"
    done = subprocess.run([script, model, DOMAIN, problem, plan], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert gideon_cd.validate(str(DOMAIN), str(problem), str(plan)).valid
    unreachable = tmp_path / "unreachable.pddl"
    unreachable.write_text(FRESH.replace("(link hall4 hall5) (link hall5 hall4)", ""))
    env = {**os.environ, "GIDEON_PLAN_ARGS": "--max-steps 30"}
    command = [script, model, DOMAIN, unreachable, tmp_path / "no.plan"]
    failed = subprocess.run(command, capture_output=True, timeout=120, env=env)
    assert failed.returncode == 1 and not (tmp_path / "no.plan").exists()
    assert not list(tmp_path.glob("no.plan.*"))  # no temporary left behind


@pytest.mark.slow
def test_the_calibration_times_steps_on_a_sample_of_the_dataset_and_leaves_nothing_behind(learned):
    model, _, _ = learned
    options = LearnOptions(domain=DOMAIN, examples=EXAMPLES, out=model, base="tiny")
    per_step, around = calibrate(options, records=27)
    assert 0 < per_step < around  # a tiny model's step is shorter than the run's start-up
    assert not (model / "learning" / "calibration").exists()
    assert json.loads((model / "config.json").read_text())["gideon_domains"] == ["porter"]  # the model untouched


_CLI_WITH_CTRL_C = (
    "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "from gideon_cd.cli import main; sys.exit(main(sys.argv[1:]))"
)


@pytest.mark.slow
def test_training_interrupted_midway_resumes_from_its_checkpoint_on_the_rerun(tmp_path):
    model = tmp_path / "dk"
    options = ["--problems", "8", "--base", "small", "--max-steps", "30", "--evaluate", "1", "--quiet"]
    command = ["learn", str(DOMAIN), *map(str, EXAMPLES), "--out", str(model), *options, "--budget", "10"]
    process = subprocess.Popen(  # Ctrl-C's handler set first: a shell's background job (`pytest ... &`) and its
        # children ignore SIGINT, which then never reached the training (seen as SigIgn 0x1006: SIGINT and SIGQUIT)
        [sys.executable, "-c", _CLI_WITH_CTRL_C, *command],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while not list((model / "checkpoints").glob("checkpoint-*/trainer_state.json")) and time.monotonic() < deadline:
        time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 2, err
    assert "learning interrupted while training, at step" in err and "rerun the same command" in err
    interrupted = journal(model)
    assert not any(e.get("stage") == "training" for e in interrupted)
    assert main(command) == 0
    entries = journal(model)
    assert entries[: len(interrupted)] == interrupted
    assert len([e for e in entries if e["event"] == "train-plan"]) == 1  # the same plan, resumed
    assert [e["event"] for e in entries if e["event"] in ("example", "problem")] == [
        e["event"] for e in interrupted if e["event"] in ("example", "problem")
    ]  # nothing drawn or solved again
    log = [json.loads(line) for line in (model / "training_log.jsonl").read_text().splitlines()]
    stopped = next(e["step"] for e in log if e["event"] == "interrupted")
    resumed = [e for e in log if e["event"] == "data"][-1]
    assert resumed["resume"] is True and 0 < stopped < 30
    assert log[-1]["event"] == "done" and log[-1]["steps"] == 30


def test_a_checkpoint_an_interruption_left_half_written_is_removed_before_resuming(tmp_path):
    whole, torn = tmp_path / "checkpoint-6", tmp_path / "checkpoint-12"
    for folder in (whole, torn):
        folder.mkdir()
        (folder / "model.safetensors").write_bytes(b"")
    (whole / "trainer_state.json").write_text("{}")
    assert remove_torn_checkpoints(tmp_path) == [torn]
    assert whole.is_dir() and not torn.exists()
