"""Samples as token ids and labels, batches, and the constrained loss.

The loss covers the plan tokens and EOS only (the prompt's labels are ``IGNORE_INDEX``), and
with ``constrained_loss`` only the choice among the tokens the state constraint allows at each
of them (:func:`attach_allowed`, :func:`constrained_loss_trainer`), optionally plus a weighted
ordinary cross-entropy over the whole vocabulary (``unaided_weight``: :func:`mixed_answer_loss`).
Samples longer than the cut-off are dropped whole and counted.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from gideon_cd.lm.prompts import STEPWISE_FORMATS, answer_ids, plan_path, prompt_ids
from gideon_cd.lm.training.records import record_domain, record_task

if TYPE_CHECKING:
    from gideon_cd.pddl.simulator import Simulator, State

IGNORE_INDEX = -100


@dataclass
class EncodedSplit:
    """Tokenized samples of one split, plus what was dropped."""

    samples: list[dict[str, list[int]]]
    kept: list[int]  # index of each sample's record
    dropped_too_long: int
    total: int
    max_length: int = 0


def encode_sample(tokenizer, prompt: str, answer: str, cutoff: int) -> dict[str, list[int]] | None:
    """Token ids and labels of one sample, or None when it is longer than ``cutoff``.

    Prompt and answer are tokenized separately (the prompt exactly as at planning
    time) so that the labels are -100 on exactly the prompt tokens.
    """
    prompt_tokens = prompt_ids(tokenizer, prompt)
    answer_tokens = answer_ids(tokenizer, answer) + [tokenizer.eos_token_id]
    if len(prompt_tokens) + len(answer_tokens) > cutoff:
        return None
    return {
        "input_ids": prompt_tokens + answer_tokens,
        "labels": [IGNORE_INDEX] * len(prompt_tokens) + answer_tokens,
    }


def encode_split(tokenizer, prompts: Sequence[str], answers: Sequence[str], cutoff: int) -> EncodedSplit:
    samples, kept, longest = [], [], 0
    for i, (prompt, answer) in enumerate(zip(prompts, answers)):
        sample = encode_sample(tokenizer, prompt, answer, cutoff)
        if sample is not None:
            samples.append(sample)
            kept.append(i)
            longest = max(longest, len(sample["input_ids"]))
    return EncodedSplit(samples, kept, len(prompts) - len(samples), len(prompts), longest)


class PadCollator:
    """Right-pads a batch: pad id for inputs, -100 for labels, and the attention mask.

    With ``vocab_width`` and samples that carry ``allowed`` (:func:`attach_allowed`), the batch
    also holds ``answer_positions`` (the flat index ``row * width + t`` of each answer token)
    and ``answer_allowed`` (one boolean row over the vocabulary per answer token), which the
    trainer of :func:`constrained_loss_trainer` reads; with samples that carry ``unaided``
    (:func:`mark_unaided`), ``answer_unaided`` too: per answer token, whether the unaided term counts it.
    """

    def __init__(self, pad_token_id: int, vocab_width: int | None = None):
        self.pad_token_id = pad_token_id
        self.vocab_width = vocab_width

    def __call__(self, batch: list[dict[str, Any]]) -> dict[str, Any]:
        import torch

        width = max(len(s["input_ids"]) for s in batch)
        ids, labels, mask = [], [], []
        for s in batch:
            pad = width - len(s["input_ids"])
            ids.append(s["input_ids"] + [self.pad_token_id] * pad)
            labels.append(s["labels"] + [IGNORE_INDEX] * pad)
            mask.append([1] * len(s["input_ids"]) + [0] * pad)
        out = {"input_ids": torch.tensor(ids), "labels": torch.tensor(labels), "attention_mask": torch.tensor(mask)}
        if self.vocab_width is not None:
            out.update(self._answer_masks(batch, width))
        return out

    def _answer_masks(self, batch: list[dict[str, Any]], width: int) -> dict[str, Any]:
        import torch

        positions: list[int] = []
        rows: list[Any] = []
        unaided: list[bool] = []
        for r, s in enumerate(batch):
            first = len(s["input_ids"]) - len(s["allowed"])
            positions.extend(r * width + first + j for j in range(len(s["allowed"])))
            rows.extend(s["allowed"])
            unaided.extend([s.get("unaided", True)] * len(s["allowed"]))
        allowed = torch.zeros(len(rows), self.vocab_width, dtype=torch.bool)
        for i, ids in enumerate(rows):
            allowed[i, torch.tensor(ids) if ids is not None else slice(None)] = True
        out = {"answer_positions": torch.tensor(positions, dtype=torch.long), "answer_allowed": allowed}
        if any("unaided" in s for s in batch):
            out["answer_unaided"] = torch.tensor(unaided, dtype=torch.bool)
        return out


def mark_unaided(split: EncodedSplit, owners: Sequence[int], records: Sequence[dict[str, Any]], domains) -> int:
    """Mark each sample of ``split`` with whether the unaided term counts it: whether the record it came from
    (``owners``, per prompt the split was encoded from, index ``records``) is of one of ``domains``. Returns how
    many it counts."""
    wanted = set(domains)
    counted = [record_domain(record) in wanted for record in records]  # once a record, not once a sample
    for sample, index in zip(split.samples, split.kept):
        sample["unaided"] = counted[owners[index]]
    return sum(sample["unaided"] for sample in split.samples)


def constrained_loss_trainer(unaided_weight: float = 0.0):
    """The ``Trainer`` subclass whose loss is the cross-entropy over the allowed tokens only, plus
    ``unaided_weight`` times the ordinary cross-entropy over the whole vocabulary (:func:`mixed_answer_loss`).

    At every answer position, the logits of the tokens the state constraint would mask at
    planning time are set to ``-inf`` before the softmax, so the loss measures the choice among
    the executable continuations, which is all that planning in state mode ever asks of the
    model; with ``unaided_weight`` 0 no gradient goes to telling inapplicable actions apart from
    applicable ones. A positive weight also teaches the model to write the action unaided (free
    and grammar modes, which mask nothing or only the syntax); both parts go to the log beside the loss.
    """
    from transformers import Trainer

    class ConstrainedLossTrainer(Trainer):
        weight = unaided_weight

        def compute_loss(self, model, inputs, return_outputs=False, num_items_in_batch=None):
            positions = inputs.pop("answer_positions")
            allowed = inputs.pop("answer_allowed")
            counted = inputs.pop("answer_unaided", None)
            inputs.pop("labels")  # the answer tokens are read from input_ids; the model computes no loss of its own
            outputs = model(**inputs)
            count = num_items_in_batch if num_items_in_batch is not None else positions.numel()
            loss, parts = mixed_answer_loss(
                outputs.logits, inputs["input_ids"], positions, allowed, self.weight, max(1, int(count)), counted
            )
            if self.weight:
                self._add_parts("train" if model.training else "eval", parts, inputs["input_ids"].shape[0])
            return (loss, outputs) if return_outputs else loss

        def _add_parts(self, phase: str, parts, rows: int) -> None:
            """Sum the batch's two loss parts, weighted by its rows as the Trainer's eval loss is, until the
            next log of ``phase`` (train or eval) reads them."""
            sums = self.__dict__.setdefault("loss_parts", {}).setdefault(phase, [0.0, 0.0, 0])
            sums[0], sums[1] = sums[0] + rows * parts[0].item(), sums[1] + rows * parts[1].item()
            sums[2] += rows

        def log(self, logs, *args, **kwargs):
            parts = self.__dict__.get("loss_parts", {})
            for phase, prefix, key in (("train", "", "loss"), ("eval", "eval_", "eval_loss")):
                sums = parts.pop(phase, None)
                if sums and key in logs:
                    logs[f"{prefix}constrained_loss"] = sums[0] / sums[2]
                    logs[f"{prefix}unaided_loss"] = sums[1] / sums[2]
            super().log(logs, *args, **kwargs)

    return ConstrainedLossTrainer


def mixed_answer_loss(logits, input_ids, positions, allowed, unaided_weight: float, count: int, counted=None):
    """(loss, (constrained, unaided)) of a :class:`PadCollator` batch: the cross-entropy over the allowed
    tokens plus ``unaided_weight`` times the one over every token, each summed over the answer tokens (the
    unaided one over those ``counted`` marks, where given: :func:`mark_unaided`) and divided by ``count``;
    the parts detached (the unaided one 0 where the weight is 0: it is not computed then)."""
    import torch

    scores, targets = allowed_answer_scores(logits, input_ids, positions, allowed)
    constrained = torch.nn.functional.cross_entropy(scores, targets, reduction="sum") / count
    if not unaided_weight:
        return constrained, (constrained.detach(), torch.zeros(()))
    rows = logits.reshape(-1, logits.shape[-1]).index_select(0, positions - 1).float()
    terms = torch.nn.functional.cross_entropy(rows, targets, reduction="none")
    if counted is not None:
        terms = terms * counted.to(terms.device)
    unaided = terms.sum() / count
    return constrained + unaided_weight * unaided, (constrained.detach(), unaided.detach())


def allowed_answer_scores(logits, input_ids, positions, allowed):
    """(scores, tokens) of a :class:`PadCollator` batch's answer tokens: per token, the float scores
    that predict it with every token the state constraint does not allow at ``-inf``, and the token."""
    rows = logits.reshape(-1, logits.shape[-1]).index_select(0, positions - 1).float()
    scores = rows.masked_fill(~allowed.to(rows.device), float("-inf"))
    return scores, input_ids.reshape(-1).index_select(0, positions)


@dataclass(frozen=True)
class SampleRoot:
    """Where a sample's answer starts under the state constraint: its problem's simulator, the
    state, and the most actions the answer may hold (1 in a stepwise format)."""

    sim: Simulator
    state: State
    max_steps: int


def record_roots(records: Sequence[dict[str, Any]], fmt: str) -> list[SampleRoot]:
    """One root per sample of :func:`record_samples` (same records, same format), in its order."""
    from gideon_cd.pddl.plan_text import parse_plan
    from gideon_cd.pddl.simulator import Simulator

    roots: list[SampleRoot] = []
    for record in records:
        sim = Simulator(record_task(record))
        if fmt in STEPWISE_FORMATS:
            roots.extend(SampleRoot(sim, state, 1) for state in plan_path(sim, parse_plan(record["output"]).actions))
        else:
            roots.append(SampleRoot(sim, sim.initial_state, 10**9))
    return roots


def attach_allowed(tokenizer, split: EncodedSplit, roots: Sequence[SampleRoot]) -> int:
    """Give each sample of ``split`` the ids the state constraint allows before each answer token.

    ``roots`` is indexed like the prompts ``split`` was encoded from. Loop avoidance is off (a
    superset of what planning allows): the loss ranks every applicable action. A sample whose
    answer the constraint would not let through (a plan text that is not canonical, say) keeps
    no mask (``None`` rows: every token counts) and is counted in the return value.
    """
    from gideon_cd.decoding.constraint import TokenConstraint
    from gideon_cd.decoding.plan_tree import PlanTree

    constraint = TokenConstraint(tokenizer)
    unmasked = 0
    for sample, index in zip(split.samples, split.kept):
        root = roots[index]
        cursor = constraint.start(PlanTree(root.sim, root.state, max_steps=root.max_steps, avoid_loops=False))
        answer = sample["input_ids"][sample["labels"].count(IGNORE_INDEX) :]
        allowed = []
        for token in answer:
            ids = constraint.allowed(cursor)
            allowed.append(ids)
            if token not in ids:
                allowed = [None] * len(answer)
                unmasked += 1
                break
            cursor = constraint.advance(cursor, token)
        sample["allowed"] = allowed
    return unmasked
