"""Training with --constrained-loss: the state constraint's mask, and the allowed-only cross-entropy."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from gideon_cd.decoding.plan_tree import action_line
from gideon_cd.lm.planning import plan
from gideon_cd.lm.prompts import answer_ids
from gideon_cd.lm.tokenizer import train_tokenizer
from gideon_cd.lm.training import (
    LOG_NAME,
    PadCollator,
    TrainConfig,
    attach_allowed,
    constrained_loss_trainer,
    encode_split,
    pddl_names,
    record_roots,
    record_samples,
    train,
)
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.plan_text import format_plan, read_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import parse_task
from gideon_cd.resources import domain_path, domains_dir


def blocksworld_records() -> list[dict]:
    domain_text = domain_path("blocksworld").read_text()
    records = []
    for problem in sorted((domains_dir() / "blocksworld" / "examples").glob("*.pddl")):
        output = format_plan(read_plan(problem.with_suffix(".plan")).actions)
        records.append({"instruction": domain_text, "input": problem.read_text(), "output": output, "domain": "x"})
    return records


@pytest.fixture(scope="module")
def tokenizer():
    records = blocksworld_records()
    prompts, answers, _ = record_samples(records, "step")
    return train_tokenizer([p + a for p, a in zip(prompts, answers)], vocab_size=500, names=pddl_names(records))


def decoded(tokenizer, ids) -> set[str]:
    return {tokenizer.decode([int(i)]) for i in ids}


@pytest.mark.parametrize("fmt", ["step", "compact"])
def test_every_answer_token_is_allowed_and_the_first_are_the_applicable_actions(tokenizer, fmt):
    records = blocksworld_records()
    prompts, answers, _ = record_samples(records, fmt)
    split = encode_split(tokenizer, prompts, answers, cutoff=10_000)
    roots = record_roots(records, fmt)
    assert len(roots) == len(prompts)
    assert attach_allowed(tokenizer, split, roots) == 0
    for sample, index in zip(split.samples, split.kept):
        answer = sample["input_ids"][len(sample["input_ids"]) - len(sample["allowed"]) :]
        assert all(token in ids for token, ids in zip(answer, sample["allowed"]))
        assert list(sample["allowed"][-1]) == [tokenizer.eos_token_id]  # after the answer only EOS may come
        root = roots[index]
        lines = [action_line(a) for a in root.sim.applicable(root.state)]
        first = decoded(tokenizer, sample["allowed"][0])
        assert {tokenizer.decode(answer_ids(tokenizer, line)[:1]) for line in lines} <= first
        assert all(any(line.startswith(t) for line in lines) for t in first)  # each starts an applicable action


def test_an_answer_the_constraint_rejects_trains_unmasked_and_is_counted(tokenizer):
    records = blocksworld_records()[:1]
    task = parse_task(records[0]["instruction"], records[0]["input"])
    sim = Simulator(task)
    first, second = sorted(task.objects)[:2]
    inapplicable = GroundAction("stack", (first, second))  # the hand is empty in every initial state
    assert not sim.is_applicable(sim.initial_state, inapplicable)
    prompts, answers, _ = record_samples(records, "step")
    answers[0] = action_line(inapplicable)
    split = encode_split(tokenizer, prompts, answers, cutoff=10_000)
    assert attach_allowed(tokenizer, split, record_roots(records, "step")) == 1
    assert all(row is None for row in split.samples[0]["allowed"])
    assert all(row is not None for s in split.samples[1:] for row in s["allowed"])


def test_the_loss_is_cross_entropy_over_the_allowed_tokens_only(tokenizer):
    records = blocksworld_records()[:2]
    prompts, answers, _ = record_samples(records, "step")
    split = encode_split(tokenizer, prompts, answers, cutoff=10_000)
    attach_allowed(tokenizer, split, record_roots(records, "step"))
    width = len(tokenizer)
    batch = PadCollator(tokenizer.pad_token_id, width)(split.samples[:3])
    logits = torch.randn(*batch["input_ids"].shape, width)

    class Fixed(torch.nn.Module):  # a model whose logits are known: the loss is checked by hand
        def forward(self, **inputs):
            return type("Out", (), {"logits": logits})()

    trainer_class = constrained_loss_trainer()
    trainer = trainer_class.__new__(trainer_class)  # compute_loss reads no trainer state: no Trainer set-up needed
    loss = trainer.compute_loss(Fixed(), dict(batch))
    expected, count = 0.0, 0
    for row, sample in enumerate(split.samples[:3]):
        first = len(sample["input_ids"]) - len(sample["allowed"])
        for j, ids in enumerate(sample["allowed"]):
            scores = logits[row, first + j - 1, torch.tensor(ids)]
            target = list(ids).index(sample["input_ids"][first + j])
            expected -= torch.log_softmax(scores, 0)[target].item()
            count += 1
    assert loss.item() == pytest.approx(expected / count, rel=1e-5)


def test_training_with_the_constrained_loss_logs_it_and_plans(tmp_path: Path):
    folder = tmp_path / "dataset"
    folder.mkdir()
    records = blocksworld_records()
    for split, rows in (("train", records * 2), ("val", records[:1])):
        (folder / f"{split}.json").write_text(json.dumps(rows))
    out = tmp_path / "model"
    summary = train(
        TrainConfig(
            data=folder,
            base="tiny",
            out=out,
            max_steps=4,
            batch_size=8,
            prompt_format="step",
            constrained_loss=True,
            validity_sample=1,
            validity_max_steps=3,
        )
    )
    log = [json.loads(line) for line in (out / LOG_NAME).read_text().splitlines()]
    data = next(e for e in log if e["event"] == "data")
    assert data["constrained_loss"] is True and data["unmasked_samples"] == {"train": 0, "val": 0}
    assert summary.final_val_loss is not None and summary.final_val_loss > 0
    problem = sorted((domains_dir() / "blocksworld" / "examples").glob("*.pddl"))[0]
    result = plan(domain_path("blocksworld"), problem, model=str(out), mode="state", max_steps=3)
    assert result.report.failure is None and len(result.actions) >= 1
