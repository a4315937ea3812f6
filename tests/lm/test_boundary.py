"""The prompt/answer boundary: training's labels, search's scores and the state constraint split it alike.

SentencePiece-style tokenizers mark the start of a text as a word start (``▁``);
an answer tokenized as a text of its own began with ``▁(`` (text `` (``), a token
the state constraint never lets a model write after the prompt's newline, and a
T5-style tokenizer put ``</s>`` between prompt and answer. Byte-level BPE (Qwen2)
had neither problem and must tokenize exactly as before.
"""

from __future__ import annotations

import pytest
import torch

from gideon_cd.decoding.state import StateConstraintProcessor
from gideon_cd.decoding.vocab import vocab_index
from gideon_cd.lm.loading import LoadedModel
from gideon_cd.lm.prompts import answer_ids, build_prompt, prompt_ids, step_samples
from gideon_cd.lm.search import _Scorer
from gideon_cd.lm.training import IGNORE_INDEX, encode_sample
from gideon_cd.pddl.plan_text import format_plan, read_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import load_task
from gideon_cd.resources import domains_dir
from tests.helpers.tiny_models import SENTENCEPIECE_STYLES, build_model, build_sentencepiece_tokenizer, tiny

pytestmark = pytest.mark.usefixtures("one_torch_thread")

STYLES = (*SENTENCEPIECE_STYLES, "sentencepiece", "byte_bpe")
EXAMPLE = domains_dir() / "joint_bar" / "examples" / "problem_00001"


def tokenizer_of(style: str):
    return tiny(style)[1] if style in ("sentencepiece", "byte_bpe") else build_sentencepiece_tokenizer(style)


def example():
    task = load_task(EXAMPLE.parent.parent / "domain.pddl", EXAMPLE.with_suffix(".pddl"))
    return task, read_plan(EXAMPLE.with_suffix(".plan")).actions


def samples(task, actions) -> list[tuple[str, str]]:
    """A whole-plan sample (compact format) and the step samples along the same plan."""
    return [(build_prompt(task, "compact"), format_plan(actions)), *step_samples(task, actions)[:3]]


def allowed_after(proc: StateConstraintProcessor, ids: list[int]) -> set[int]:
    prompt = [proc.eos_id] * 3  # any prompt: only what follows it counts
    proc.prompt_length = len(prompt)
    out = proc(torch.tensor([prompt + ids]), torch.zeros(1, proc.vocab.vocab_size))
    return set(torch.isfinite(out[0]).nonzero().flatten().tolist())


@pytest.mark.parametrize("style", STYLES)
def test_training_labels_are_the_answer_text_after_the_planning_prompt(style):
    tokenizer = tokenizer_of(style)
    texts = vocab_index(tokenizer).texts
    for prompt, answer in samples(*example()):
        sample = encode_sample(tokenizer, prompt, answer, cutoff=10**6)
        planning_prompt = prompt_ids(tokenizer, prompt)
        assert sample["input_ids"][: len(planning_prompt)] == planning_prompt
        assert planning_prompt[-1] != tokenizer.eos_token_id  # a prompt is continued, not ended
        labels = [t for t in sample["labels"] if t != IGNORE_INDEX]
        assert len(labels) == len(sample["labels"]) - len(planning_prompt)
        assert labels[-1] == tokenizer.eos_token_id
        assert "".join(texts[t] or "?" for t in labels[:-1]) == answer, tokenizer.convert_ids_to_tokens(labels)


@pytest.mark.parametrize("style", STYLES)
def test_the_state_constraint_allows_every_token_training_teaches(style):
    tokenizer = tokenizer_of(style)
    task, actions = example()
    prompt, answer = samples(task, actions)[0]
    labels = answer_ids(tokenizer, answer) + [tokenizer.eos_token_id]
    proc = StateConstraintProcessor(tokenizer, Simulator(task))
    for j, token in enumerate(labels):
        assert token in allowed_after(proc, labels[:j]), (j, tokenizer.convert_ids_to_tokens(labels[: j + 1]))


@pytest.mark.parametrize("style", STYLES)
def test_search_scores_an_answer_as_training_computes_its_loss(style):
    tokenizer = tokenizer_of(style)
    model = build_model(tokenizer, layers=1)
    scorer = _Scorer(LoadedModel(model, tokenizer, "compact"), 0.0)
    task, actions = example()
    prompt, answer = samples(task, actions)[1]  # a step sample: short
    sample = encode_sample(tokenizer, prompt, answer, cutoff=10**6)
    scored = scorer.token_logprobs(scorer.prompt_ids(prompt), [scorer.answer_ids(answer)])[0]
    with torch.inference_mode():
        out = model(input_ids=torch.tensor([sample["input_ids"]]), labels=torch.tensor([sample["labels"]]))
        logits = model(input_ids=torch.tensor([sample["input_ids"]])).logits[0].float().log_softmax(-1)
    assert len(scored) + 1 == sum(t != IGNORE_INDEX for t in sample["labels"])  # the answer's tokens, then EOS
    end = float(logits[len(sample["input_ids"]) - 2, tokenizer.eos_token_id])
    assert -float(out.loss) * (len(scored) + 1) == pytest.approx(sum(scored) + end, rel=1e-4)


def test_byte_level_answers_tokenize_as_a_text_of_their_own():
    tokenizer = tiny("byte_bpe")[1]
    answer = "(move-link j1 a90 a0)\n(turn j2)\n"
    assert answer_ids(tokenizer, answer) == tokenizer(answer, add_special_tokens=False)["input_ids"]
