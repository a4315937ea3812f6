"""``gideon-cd train``: the summary line it prints after a real (one-step) run, its options' help and checks.

Training itself, and that each option sets the ``TrainConfig`` field of its name, are checked in
``tests/lm/test_training.py``.
"""

from __future__ import annotations

import json
import re
from dataclasses import fields

import pytest

from gideon_cd.cli import main
from gideon_cd.lm.training import TrainConfig
from gideon_cd.pddl.plan_text import format_plan, read_plan
from gideon_cd.resources import domain_path

BLOCKS = domain_path("blocksworld")


def records() -> list[dict]:
    made = []
    for problem in sorted(BLOCKS.parent.glob("examples/*.pddl"))[:3]:
        plan = format_plan(read_plan(problem.with_suffix(".plan")).actions)
        made.append({"instruction": BLOCKS.read_text(), "input": problem.read_text(), "output": plan})
    return made


@pytest.mark.slow  # a tokenizer and a tiny model trained for one step: about 4 s with transformers loaded
def test_the_summary_line_says_what_the_run_did(tmp_path, capsys, one_torch_thread):
    data = tmp_path / "dataset"
    data.mkdir()
    (data / "train.json").write_text(json.dumps(records()))
    (data / "val.json").write_text(json.dumps(records()[:1]))
    out = tmp_path / "model"
    argv = ["train", "--data", str(data), "--base", "tiny", "--out", str(out), "--max-steps", "1"]
    assert main([*argv, "--batch-size", "3", "--validity-sample", "0"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    summary = json.loads((out / "training_summary.json").read_text())
    assert summary["steps"] == 1 and summary["train_samples"] == 3
    assert re.fullmatch(
        rf"trained tiny for 1 steps \({summary['epochs']:.2f} epochs, \d+ s\) on 3 samples; "
        rf"val loss {summary['final_val_loss']:.4f}; validation validity: not measured; saved to {re.escape(str(out))}",
        line,
    ), line
    assert (out / "config.json").is_file()


def test_the_help_shows_each_fields_default_and_none_where_the_base_decides(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["train", "--help"])
    assert exit_.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    defaults = {f.name: f.default for f in fields(TrainConfig)}
    sample, modes = defaults["validity_sample"], ",".join(defaults["validity_modes"])
    assert f"--validity-sample VALIDITY_SAMPLE val problems planned at each evaluation (default {sample})" in text
    assert f"measure ('' for none) (default {modes})" in text
    assert f"--lora-r LORA_R (default {defaults['lora_r']})" in text
    assert defaults["epochs"] is None and "--epochs EPOCHS --lr" in text  # the base's own default: none shown
    assert "(default False)" not in text  # flags show none


@pytest.mark.parametrize(
    "options, message",
    [
        (["--prompt-format", "verse"], "argument --prompt-format: invalid choice: 'verse'"),
        (["--precision", "fp8"], "argument --precision: invalid choice: 'fp8'"),
        (["--epochs", "many"], "argument --epochs: invalid float value: 'many'"),
    ],
)
def test_bad_option_values_exit_2_before_training(tmp_path, capsys, options, message):
    with pytest.raises(SystemExit) as exit_:
        main(["train", "--data", str(tmp_path), "--base", "tiny", "--out", str(tmp_path / "m"), *options])
    assert exit_.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "m").exists()
