"""Training with --constrained-loss: the state constraint's mask, the allowed-only cross-entropy, and the
mixed loss that adds the full-vocabulary cross-entropy (--unaided-weight)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from gideon_cd.decoding.plan_tree import action_line
from gideon_cd.errors import ConfigError, GideonError
from gideon_cd.lm.planning import plan
from gideon_cd.lm.prompts import answer_ids
from gideon_cd.lm.sizes import build_scratch_config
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
from gideon_cd.pddl.plan_text import format_plan, parse_plan, read_plan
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


def small_batch(tokenizer, n: int = 3) -> tuple[dict, list[dict]]:
    """A :class:`PadCollator` batch of the first step samples of two blocksworld problems, with their masks."""
    records = blocksworld_records()[:2]
    prompts, answers, _ = record_samples(records, "step")
    split = encode_split(tokenizer, prompts, answers, cutoff=10_000)
    attach_allowed(tokenizer, split, record_roots(records, "step"))
    return PadCollator(tokenizer.pad_token_id, len(tokenizer))(split.samples[:n]), split.samples[:n]


def tiny_qwen2(tokenizer):
    """A freshly initialised tiny Qwen2 of the test's tokenizer (seeded: the same weights every run)."""
    from transformers import Qwen2ForCausalLM

    torch.manual_seed(0)
    return Qwen2ForCausalLM(build_scratch_config("tiny", tokenizer)).eval()


def hand_losses(logits, samples) -> tuple[float, float]:
    """(allowed-only, full-vocabulary) cross-entropy of the samples' answer tokens, averaged, token by token;
    the full one over the samples marked ``unaided`` only, where a sample says (divided by every token)."""
    constrained, full, count = 0.0, 0.0, 0
    for row, sample in enumerate(samples):
        counted = sample.get("unaided", True)
        first = len(sample["input_ids"]) - len(sample["allowed"])
        for j, ids in enumerate(sample["allowed"]):
            token = sample["input_ids"][first + j]
            scores = logits[row, first + j - 1]
            constrained -= torch.log_softmax(scores[torch.tensor(ids)], 0)[list(ids).index(token)].item()
            full -= counted * torch.log_softmax(scores, 0)[token].item()
            count += 1
    return constrained / count, full / count


@pytest.mark.parametrize("weight", [0.0, 0.5, 2.0])
def test_the_mixed_loss_is_the_constrained_loss_plus_the_weighted_full_cross_entropy(tokenizer, weight):
    batch, samples = small_batch(tokenizer)
    model = tiny_qwen2(tokenizer)
    with torch.no_grad():
        logits = model(input_ids=batch["input_ids"], attention_mask=batch["attention_mask"]).logits
        plain_class, mixed_class = constrained_loss_trainer(), constrained_loss_trainer(weight)
        plain = plain_class.__new__(plain_class).compute_loss(model, dict(batch))
        mixed = mixed_class.__new__(mixed_class).compute_loss(model, dict(batch))
    constrained, full = hand_losses(logits, samples)
    assert full > constrained > 0  # the full softmax also spreads mass over the masked tokens
    assert plain.item() == pytest.approx(constrained, rel=1e-5)
    assert mixed.item() == pytest.approx(constrained + weight * full, rel=1e-5)
    if weight == 0.0:
        assert mixed.item() == plain.item()


def test_the_unaided_term_counts_only_the_samples_marked_for_it(tokenizer):
    _, samples = small_batch(tokenizer)
    for i, sample in enumerate(samples):
        sample["unaided"] = i == 1
    batch = PadCollator(tokenizer.pad_token_id, len(tokenizer))(samples)
    assert batch["answer_unaided"].tolist() == [i == 1 for i, s in enumerate(samples) for _ in s["allowed"]]
    model = tiny_qwen2(tokenizer)
    with torch.no_grad():
        logits = model(input_ids=batch["input_ids"], attention_mask=batch["attention_mask"]).logits
        mixed_class = constrained_loss_trainer(2.0)
        mixed = mixed_class.__new__(mixed_class).compute_loss(model, dict(batch))
    constrained, full = hand_losses(logits, samples)
    _, every_full = hand_losses(logits, [{k: v for k, v in s.items() if k != "unaided"} for s in samples])
    assert 0 < full < every_full
    assert mixed.item() == pytest.approx(constrained + 2.0 * full, rel=1e-5)


def test_the_mixed_loss_sends_gradient_to_the_masked_tokens_and_the_constrained_loss_does_not(tokenizer):
    batch, samples = small_batch(tokenizer, n=1)
    ever_allowed = {t for ids in samples[0]["allowed"] for t in ids}
    masked = [t for t in range(len(tokenizer)) if t not in ever_allowed]  # at every answer position
    grads = {}
    for weight in (0.0, 1.0):
        model = tiny_qwen2(tokenizer)
        trainer_class = constrained_loss_trainer(weight)
        trainer_class.__new__(trainer_class).compute_loss(model, dict(batch)).backward()
        grads[weight] = model.lm_head.weight.grad  # tied to the embeddings: their rows are the tokens' logits
    first_prompt_tokens = set(samples[0]["input_ids"])
    untouched = [t for t in masked if t not in first_prompt_tokens]  # rows that only the logits could move
    assert untouched
    assert grads[0.0][untouched].abs().max().item() == 0.0
    assert grads[1.0][untouched].abs().max().item() > 0.0


def test_an_unaided_weight_needs_the_constrained_loss_and_is_not_negative(tmp_path: Path):
    with pytest.raises(ConfigError, match="constrained"):
        TrainConfig(data=tmp_path, base="tiny", out=tmp_path, unaided_weight=0.5).resolved()
    with pytest.raises(ConfigError, match="at least 0"):
        TrainConfig(data=tmp_path, base="tiny", out=tmp_path, constrained_loss=True, unaided_weight=-1).resolved()


def test_unaided_domains_need_a_weight_and_must_be_training_domains(tmp_path: Path):
    with pytest.raises(ConfigError, match="weight above 0"):
        TrainConfig(data=tmp_path, base="tiny", out=tmp_path, constrained_loss=True, unaided_domains=("x",)).resolved()
    folder = mixed_loss_dataset(tmp_path)
    # the records' own domain names (canonical names would call both blocksworld)
    config = mixed_loss_config(folder, tmp_path / "model", unaided_domains=("x", "nowhere"), canonical_names=False)
    with pytest.raises(GideonError, match="nowhere, not among the training domains: x, y"):
        train(config)
    assert not (tmp_path / "model" / LOG_NAME).exists()


def test_unaided_domains_limit_the_term_to_their_samples_and_the_log_counts_them(tmp_path: Path):
    out = tmp_path / "model"
    train(mixed_loss_config(mixed_loss_dataset(tmp_path), out, unaided_domains=("y",), canonical_names=False))
    log = [json.loads(line) for line in (out / LOG_NAME).read_text().splitlines()]
    data = next(e for e in log if e["event"] == "data")
    records = blocksworld_records()
    y_samples = sum(len(parse_plan(r["output"]).actions) for r in records[1::2])  # one step sample an action
    assert data["unaided_domains"] == ["y"]
    assert data["unaided_samples"] == {"train": y_samples, "val": 0}
    assert 0 < y_samples < data["train_samples"]


def mixed_loss_dataset(tmp_path: Path) -> Path:
    """A dataset folder of the blocksworld examples, every other one named domain ``y`` (the rest ``x``)."""
    folder = tmp_path / "dataset"
    folder.mkdir()
    records = [dict(r, domain="y" if i % 2 else "x") for i, r in enumerate(blocksworld_records())]
    for split, rows in (("train", records), ("val", records[:1])):
        (folder / f"{split}.json").write_text(json.dumps(rows))
    return folder


def mixed_loss_config(folder: Path, out: Path, **changes) -> TrainConfig:
    """Two steps of a tiny model with the mixed loss at weight 0.5, logging every step."""
    config = TrainConfig(
        data=folder,
        base="tiny",
        out=out,
        max_steps=2,
        batch_size=8,
        prompt_format="step",
        constrained_loss=True,
        unaided_weight=0.5,
        logging_steps=1,
        eval_steps=2,
        validity_sample=0,
        validity_modes=(),
    )
    return replace(config, **changes)


def test_training_with_the_mixed_loss_logs_both_parts(tmp_path: Path):
    out = tmp_path / "model"
    train(mixed_loss_config(mixed_loss_dataset(tmp_path), out))
    log = [json.loads(line) for line in (out / LOG_NAME).read_text().splitlines()]
    assert next(e for e in log if e["event"] == "data")["unaided_weight"] == 0.5
    steps = [e for e in log if e["event"] == "log" and "loss" in e]
    assert steps and all(e["unaided_loss"] > e["constrained_loss"] > 0 for e in steps)
    evals = [e for e in log if e["event"] == "log" and "eval_loss" in e]
    assert evals and all(
        e["eval_loss"] == pytest.approx(e["eval_constrained_loss"] + 0.5 * e["eval_unaided_loss"], rel=1e-4)
        for e in evals
    )
