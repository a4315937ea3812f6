"""Fine-tuning and from-scratch training of plan-writing language models.

Built on the plain transformers ``Trainer`` so that ``accelerate launch`` and
``torchrun`` scale it to several GPUs or nodes without changes. The base is a
local checkpoint directory or hub id of any causal LM, or a named size
(:mod:`gideon_cd.lm.sizes`) for a Qwen2 model trained from scratch with a BPE
tokenizer trained on the dataset (:mod:`gideon_cd.lm.tokenizer`).

Samples are built with :mod:`gideon_cd.lm.prompts` (the one prompt definition that
``plan()`` uses too); the loss covers the plan tokens and EOS only, and with
``constrained_loss`` only the choice among the tokens the state constraint allows at each
of them (:func:`attach_allowed`, :func:`constrained_loss_trainer`). Samples
longer than the cut-off are dropped whole and counted. After each evaluation
(each epoch by default) a callback plans a fixed sample of validation problems
with :func:`gideon_cd.lm.planning.plan` in free and state modes and appends the
validity to ``MODEL_DIR/training_log.jsonl`` beside the losses, so validity can
be drawn against training steps. The output directory records the prompt format
and the domains in ``config.json`` and needs nothing else to plan with.

With ``canonical_names`` (the default for from-scratch models) every record is first
rewritten into the names of the bundled domain it is a copy of, with canonical object
names (:func:`gideon_cd.pddl.matching.canonical_task`), as ``plan()`` rewrites a problem
for such a model (:mod:`gideon_cd.lm.recognition`): the model, and the tokenizer trained
for it, see only canonical names, whatever names the data used. A record of a domain
that is not bundled keeps its own names. The compact and step formats also record, per
domain, the static facts all training problems share (``gideon_constant_facts``), which
their prompts leave out (:mod:`gideon_cd.lm.prompts`).
"""

from __future__ import annotations

import math
import os
import random
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gideon_cd.data.dataset import SPLITS, read_split
from gideon_cd.data.storage import JsonLines, atomic_directory, atomic_write_json
from gideon_cd.decoding.modes import Mode, check_mode
from gideon_cd.errors import ConfigError, GideonError, ModelError
from gideon_cd.lm.loading import LoadedModel, pad_token_id
from gideon_cd.lm.prompts import (
    LINE_FORMATS,
    PROMPT_FORMATS,
    STEPWISE_FORMATS,
    answer_ids,
    build_prompt,
    constant_facts_to_config,
    gideon_prompt,
    plan_path,
    prompt_ids,
    shared_static_facts,
    step_samples,
)
from gideon_cd.lm.sizes import MODEL_SIZES, build_scratch_config, is_scratch_size
from gideon_cd.pddl.logic import GroundAtom

if TYPE_CHECKING:
    from gideon_cd.pddl.simulator import Simulator, State

IGNORE_INDEX = -100
LOG_NAME = "training_log.jsonl"
SUMMARY_NAME = "training_summary.json"
CHECKPOINT_DIR = "checkpoints"
TOKENIZER_DIR = "scratch_tokenizer"

# Defaults per kind of base: the paper's recipe for checkpoints, and a recipe that trains
# a small model from scratch on a CPU in minutes (a higher learning rate, bigger batches,
# the compact prompt that fits its context).
CHECKPOINT_DEFAULTS = {
    "epochs": 4.0,
    "learning_rate": 5e-5,
    "batch_size": 1,
    "grad_accum": 8,
    "cutoff": 3096,
    "prompt_format": "gideon",
    "warmup_ratio": 0.0,
}
SCRATCH_DEFAULTS = {
    "epochs": 4.0,
    "learning_rate": 2e-3,
    "batch_size": 16,
    "grad_accum": 1,
    "cutoff": 1024,
    "prompt_format": "compact",
    "warmup_ratio": 0.05,
}


@dataclass
class TrainConfig:
    """Everything one training run needs; ``None`` means the default for the kind of base."""

    data: Path
    base: str
    out: Path
    max_steps: int | None = None
    epochs: float | None = None
    learning_rate: float | None = None
    batch_size: int | None = None
    grad_accum: int | None = None
    cutoff: int | None = None
    prompt_format: str | None = None
    warmup_ratio: float | None = None
    weight_decay: float = 0.0
    lora: bool = False
    lora_r: int = 16
    lora_alpha: int = 32
    lora_dropout: float = 0.05
    resume: bool = False
    seed: int = 0
    vocab_size: int | None = None
    eval_steps: int | None = None
    save_steps: int | None = None
    validity_sample: int = 8
    validity_modes: tuple[Mode, ...] = (Mode.FREE, Mode.STATE)
    validity_max_steps: int = 200
    precision: str = "auto"
    save_dtype: str = "auto"
    max_train_samples: int | None = None
    logging_steps: int = 10
    group_by_length: bool = False
    threads: int | None = None  # CPU threads for torch; 1 is fastest on a busy shared machine
    canonical_names: bool | None = None  # train in bundled domains' names and canonical object names
    constrained_loss: bool = False  # the loss sees only the tokens the state constraint allows (attach_allowed)
    spread_indices: bool = False  # add a copy of each record with its object indices redrawn (spread_indices)

    def resolved(self) -> TrainConfig:
        """A copy with every ``None`` default filled in for this base."""
        defaults = SCRATCH_DEFAULTS if is_scratch_size(self.base) else CHECKPOINT_DEFAULTS
        values = asdict(self)
        for key, value in defaults.items():
            if values[key] is None:
                values[key] = value
        if values["vocab_size"] is None and is_scratch_size(self.base):
            values["vocab_size"] = MODEL_SIZES[self.base].vocab_size
        if values["canonical_names"] is None:
            # A from-scratch model's vocabulary is its data's names: canonical names make it every user's.
            # A checkpoint already reads any name, and by default trains on the paper's prompts unchanged.
            values["canonical_names"] = is_scratch_size(self.base)
        cfg = TrainConfig(**values)
        cfg.data, cfg.out = Path(cfg.data), Path(cfg.out)
        cfg.check()
        cfg.validity_modes = tuple(Mode(m) for m in cfg.validity_modes)
        return cfg

    def check(self) -> None:
        if self.prompt_format not in PROMPT_FORMATS:
            choices = ", ".join(PROMPT_FORMATS)
            raise ConfigError(f"unknown prompt format {self.prompt_format!r}; choose one of {choices}")
        if self.lora and is_scratch_size(self.base):
            raise ConfigError("--lora fine-tunes a checkpoint; a from-scratch model trains all its weights")
        for name in ("batch_size", "grad_accum", "cutoff"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1")
        if self.max_steps is not None and self.max_steps < 1:
            raise ConfigError("max_steps must be at least 1")
        if self.precision not in ("auto", "fp32", "fp16", "bf16"):
            raise ConfigError("precision must be auto, fp32, fp16 or bf16")
        if self.save_dtype not in ("auto", "float32", "float16", "bfloat16"):
            raise ConfigError("save_dtype must be auto, float32, float16 or bfloat16")
        for mode in self.validity_modes:
            try:
                check_mode(mode)
            except GideonError as exc:
                raise ConfigError(f"validity checks: {exc.message}") from None


@dataclass
class EncodedSplit:
    """Tokenized samples of one split, plus what was dropped."""

    samples: list[dict[str, list[int]]]
    kept: list[int]  # index of each sample's record
    dropped_too_long: int
    total: int
    max_length: int = 0


@dataclass
class TrainSummary:
    """What a run did, also written to ``MODEL_DIR/training_summary.json``."""

    out: str
    base: str
    prompt_format: str
    domains: list[str]
    train_samples: int
    val_samples: int
    dropped_too_long: dict[str, int]
    steps: int
    epochs: float
    train_seconds: float
    final_val_loss: float | None
    validity: dict[str, float] = field(default_factory=dict)
    parameters: int = 0
    config: dict[str, Any] = field(default_factory=dict)


# ----------------------------------------------------------------------------- data


def load_split(path: Path) -> list[dict[str, Any]]:
    """Read one Alpaca JSON split (checked by :func:`gideon_cd.data.dataset.read_split`)."""
    return read_split(path)


def load_dataset_dir(data: Path) -> dict[str, list[dict[str, Any]]]:
    """The splits of ``DIR/dataset`` (train required, val and test optional)."""
    data = Path(data)
    if not data.is_dir():
        raise GideonError("dataset folder not found (expected DIR/dataset with train.json)", file=str(data))
    splits = {name: load_split(data / f"{name}.json") for name in SPLITS if (data / f"{name}.json").exists()}
    if not splits.get("train"):
        raise GideonError("the dataset has no training records", file=str(data / "train.json"))
    return splits


def record_task(record: dict[str, Any]):
    """The parsed task of a record (its domain and problem text)."""
    from gideon_cd.pddl.task import parse_task

    return parse_task(record["instruction"], record["input"])


def record_prompt(record: dict[str, Any], fmt: str, constant_facts: frozenset[GroundAtom] | None = None) -> str:
    """The prompt for a record, exactly as ``plan()`` builds it for that problem (``constant_facts``: its
    domain's, for a model that records them)."""
    if fmt == "gideon":
        return gideon_prompt(record["instruction"], record["input"])
    return build_prompt(record_task(record), fmt, constant_facts=constant_facts)


ConstantFacts = dict[str, frozenset[GroundAtom]]  # per domain (as record_domain names it), the shared static facts


def record_samples(
    records: Sequence[dict[str, Any]], fmt: str, constant_facts: ConstantFacts | None = None
) -> tuple[list[str], list[str], list[int]]:
    """Prompts, answers and the index of each sample's record.

    One sample a record (prompt, whole plan), except in a stepwise format, where a record
    gives one sample per state on its plan's path (:func:`gideon_cd.lm.prompts.step_samples`).
    ``constant_facts`` (see :func:`domain_constant_facts`) gives the prompts their ``static:`` line.
    """
    from gideon_cd.pddl.plan_text import parse_plan

    prompts: list[str] = []
    answers: list[str] = []
    owners: list[int] = []
    for i, record in enumerate(records):
        shared = None if constant_facts is None else constant_facts.get(record_domain(record), frozenset())
        if fmt in STEPWISE_FORMATS:
            pairs = step_samples(record_task(record), parse_plan(record["output"]).actions, shared, fmt)
        else:
            pairs = [(record_prompt(record, fmt, shared), record["output"])]
        for prompt, answer in pairs:
            prompts.append(prompt)
            answers.append(answer)
            owners.append(i)
    return prompts, answers, owners


def record_domain(record: dict[str, Any]) -> str:
    """The record's domain name (its ``domain`` key, else parsed from the domain text)."""
    name = record.get("domain")
    return name if isinstance(name, str) and name else record_task(record).domain_name


def own_domains(records: Iterable[dict[str, Any]]) -> dict[str, str]:
    """The domains of ``records`` that are no bundled domain under any names: declared name -> domain text.

    A model trained on canonical names records them (``gideon_domain_texts``), so that ``plan()``
    recognises other copies of them by structure too, as it does the bundled domains'.
    """
    from gideon_cd.pddl.matching import match_domain

    own: dict[str, str] = {}
    seen: set[str] = set()
    for record in records:
        if record["instruction"] in seen:
            continue
        seen.add(record["instruction"])
        task = record_task(record)
        if task.domain_name not in own and match_domain(task) is None:
            own[task.domain_name] = record["instruction"]
    return own


def canonical_record(record: dict[str, Any], own: Mapping[str, str] | None = None) -> dict[str, Any]:
    """``record`` as a model trained on canonical names sees it, the way ``plan()`` shows such a model a problem.

    A copy of a bundled domain, or of one of ``own`` (see :func:`own_domains`), becomes that
    domain's text, the problem its canonical problem (:func:`gideon_cd.pddl.matching.canonical_task`)
    and the plan the same plan in those names; ``domain`` is the known domain's name. A record
    of another domain keeps its names, and its ``domain`` is the name its domain file declares
    (what ``plan()`` looks it up by).
    """
    from gideon_cd.pddl.matching import canonical_task, known_domains, match_domain
    from gideon_cd.pddl.plan_text import format_plan, parse_plan

    task = record_task(record)
    match = match_domain(task, known_domains(own))
    if match is None:
        return {**record, "domain": task.domain_name}
    canonical, renaming = canonical_task(task, match)
    actions = [renaming.action_to_canonical(a) for a in parse_plan(record["output"]).actions]
    return {
        **record,
        "instruction": canonical.domain_text,
        "input": canonical.problem_text,
        "output": format_plan(actions),
        "domain": match.domain,
    }


def spread_indices(records: Sequence[dict[str, Any]], rng: random.Random) -> list[dict[str, Any]]:
    """A copy of each record whose indexed objects (``ball3``) have new indices, drawn in order.

    Each stem's indices in a copy are a random increasing sample of 1 to
    :data:`~gideon_cd.lm.tokenizer.INDEX_HEADROOM` times that stem's largest index in
    ``records``, so the objects keep their order and the plan is the same plan. Problems
    larger than training have indices no training problem had: the scratch tokenizer gives
    them whole tokens (the same headroom), and without these copies their embeddings stay
    untrained. Shifting every index of 1x test problems by 20 took the ``ranked-todo`` model
    from 10/10 to 5/10 gripper and from 9/10 to 2/10 blocksworld problems. The copy's problem
    is written as ``canonical_task`` writes one, so its prompts are the ones ``plan()`` builds
    for a problem of those names.
    """
    from gideon_cd.lm.tokenizer import INDEX_HEADROOM, largest_indices
    from gideon_cd.pddl.logic import GroundAction, name_index
    from gideon_cd.pddl.matching import renamed_problem
    from gideon_cd.pddl.plan_text import format_plan, parse_plan

    tasks = [record_task(r) for r in records]
    largest = largest_indices(name for task in tasks for name in task.objects)
    copies = []
    for record, task in zip(records, tasks):
        reserved = {*task.predicates, *task.domain_constants, *(a.name for a in task.actions)}
        groups: dict[str, list[tuple[int, str]]] = {}
        for name in task.objects:
            stem, index = name_index(name)
            if stem in largest and index is not None and name not in task.domain_constants:
                groups.setdefault(stem, []).append((index, name))
        renaming: dict[str, str] = {}
        for stem, members in groups.items():
            free = [i for i in range(1, INDEX_HEADROOM * largest[stem] + 1) if f"{stem}{i}" not in reserved]
            drawn = sorted(rng.sample(free, len(members)))
            renaming.update((name, f"{stem}{i}") for (_, name), i in zip(sorted(members), drawn))
        steps = parse_plan(record["output"]).actions
        plan = [GroundAction(a.name, tuple(renaming.get(x, x) for x in a.args)) for a in steps]
        copy = {"input": renamed_problem(task, renaming), "output": format_plan(plan)}
        copies.append({**record, **copy, "id": f"{record.get('id')}~spread"})
    return copies


def domain_constant_facts(records: Iterable[dict[str, Any]]) -> ConstantFacts:
    """Per domain of ``records``, the static facts all its problems share (:func:`.prompts.shared_static_facts`)."""
    tasks: dict[str, list] = {}
    for record in records:
        tasks.setdefault(record_domain(record), []).append(record_task(record))
    return {name: shared_static_facts(group) for name, group in tasks.items()}


PRUNING_CHECK_PROBLEMS = 40  # problems a domain that pruning_check walks
PRUNING_CHECK_STEPS = 300  # the walks' step limit


def pruning_check(
    records: Iterable[dict[str, Any]], fmt: str, per_domain: int = PRUNING_CHECK_PROBLEMS
) -> dict[str, dict[str, int]] | None:
    """Per domain, of its first ``per_domain`` problems: how many a random walk solves with and without pruning.

    The walk is the no-model baseline (:class:`gideon_cd.planners.random_policy.RandomPolicy`,
    loop avoidance, ``PRUNING_CHECK_STEPS`` steps), once free among the applicable actions
    (``unpruned``) and once pruned to the helpful actions as state mode prunes a ``fmt`` model
    (``pruned``, :func:`gideon_cd.planners.helpful.helpful_set`). State mode prunes a domain only
    where the pruned walk solved at least as many (:func:`gideon_cd.lm.recognition.model_prunes_line`):
    pruning that loses what a blind walk finds leads into dead ends, as in spanner, whose
    relaxed plan needs one spanner for all the nuts, so that the helpful actions never hold
    the pick-ups of the others. ``None`` for a format without a line.
    """
    from gideon_cd.planners.random_policy import RandomPolicy

    if fmt not in LINE_FORMATS:
        return None
    table: dict[str, dict[str, int]] = {}
    for record in records:
        counts = table.setdefault(record_domain(record), {"problems": 0, "pruned": 0, "unpruned": 0})
        if counts["problems"] >= per_domain:
            continue
        counts["problems"] += 1
        task = record_task(record)
        for key, helpful in (("pruned", True), ("unpruned", False)):
            walk = RandomPolicy(max_steps=PRUNING_CHECK_STEPS, helpful=helpful)
            counts[key] += walk.solve(task, time_limit=60.0).solved
    return dict(sorted(table.items()))


@dataclass(frozen=True)
class ModelMetadata:
    """What a trained model records in its config for planning (the ``gideon_*`` keys), read back by
    :func:`gideon_cd.lm.loading.load_model`."""

    prompt_format: str
    domains: tuple[str, ...]
    canonical_names: bool = False
    constant_facts: ConstantFacts | None = None  # None: prompts without a static line
    domain_texts: Mapping[str, str] = field(default_factory=dict)  # its domains that are not bundled
    pruning_check: Mapping[str, Mapping[str, int]] | None = None  # per domain, random walks with and without pruning

    def write(self, config) -> None:
        config.gideon_prompt_format = self.prompt_format
        config.gideon_domains = list(self.domains)
        config.gideon_canonical_names = self.canonical_names
        if self.constant_facts is not None:
            config.gideon_constant_facts = constant_facts_to_config(self.constant_facts)
        if self.domain_texts:
            config.gideon_domain_texts = dict(self.domain_texts)
        if self.pruning_check is not None:
            config.gideon_pruning_check = {name: dict(counts) for name, counts in self.pruning_check.items()}

    def loaded(self, model, tokenizer) -> LoadedModel:
        """The in-training ``model`` as ``plan()`` takes it, planning exactly as it will once saved."""
        device = str(next(model.parameters()).device)
        extra = {
            "canonical_names": self.canonical_names,
            "constant_facts": self.constant_facts,
            "domain_texts": dict(self.domain_texts),
            "pruning_check": None if self.pruning_check is None else dict(self.pruning_check),
        }
        return LoadedModel(
            model,
            tokenizer,
            self.prompt_format,
            name="training",
            domains=self.domains,
            device=device,
            extra=extra,
        )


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
    trainer of :func:`constrained_loss_trainer` reads.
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
        for r, s in enumerate(batch):
            first = len(s["input_ids"]) - len(s["allowed"])
            positions.extend(r * width + first + j for j in range(len(s["allowed"])))
            rows.extend(s["allowed"])
        allowed = torch.zeros(len(rows), self.vocab_width, dtype=torch.bool)
        for i, ids in enumerate(rows):
            allowed[i, torch.tensor(ids) if ids is not None else slice(None)] = True
        return {"answer_positions": torch.tensor(positions, dtype=torch.long), "answer_allowed": allowed}


def constrained_loss_trainer():
    """The ``Trainer`` subclass whose loss is the cross-entropy over the allowed tokens only.

    At every answer position, the logits of the tokens the state constraint would mask at
    planning time are set to ``-inf`` before the softmax, so the loss measures the choice among
    the executable continuations, which is all that planning in state mode ever asks of the
    model; no gradient goes to telling inapplicable actions apart from applicable ones.
    """
    import torch
    from transformers import Trainer

    class ConstrainedLossTrainer(Trainer):
        def compute_loss(self, model, inputs, return_outputs=False, num_items_in_batch=None):
            positions = inputs.pop("answer_positions")
            allowed = inputs.pop("answer_allowed")
            inputs.pop("labels")  # the answer tokens are read from input_ids; the model computes no loss of its own
            outputs = model(**inputs)
            scores, targets = allowed_answer_scores(outputs.logits, inputs["input_ids"], positions, allowed)
            loss = torch.nn.functional.cross_entropy(scores, targets, reduction="sum")
            count = num_items_in_batch if num_items_in_batch is not None else targets.numel()
            loss = loss / max(1, int(count))
            return (loss, outputs) if return_outputs else loss

    return ConstrainedLossTrainer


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


# ----------------------------------------------------------------------------- logging and validity


class JsonlLog:
    """Append-only JSON-lines log (one object per event); survives interruption and resume."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._lines = JsonLines(self.path, default=_json_default)

    def write(self, event: str, **fields: Any) -> None:
        self._lines.append({"event": event, "time": round(time.time(), 3), **fields})

    def read(self) -> list[dict[str, Any]]:
        return list(self._lines.entries())


def _json_default(value: Any) -> Any:
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "item"):
        return value.item()
    return str(value)


def measure_validity(  # noqa: PLR0913 -- the evaluation's options
    model,
    tokenizer,
    records: Sequence[dict[str, Any]],
    metadata: ModelMetadata,
    modes: Iterable[Mode] = (Mode.FREE, Mode.STATE),
    max_steps: int = 200,
    free_max_new_tokens: int | None = None,
    batch_size: int | None = None,
) -> dict[str, Any]:
    """Plan each record's problem in each mode with :func:`gideon_cd.lm.batch.plan_many`; the fraction of valid
    plans per mode.

    ``free_max_new_tokens`` bounds free-mode generation (an early model may never
    emit EOS; the constrained modes are bounded by ``max_steps`` already).
    ``batch_size`` problems are decoded together (default: the batch module's);
    greedy plans are those ``plan()`` gives one by one.
    """
    from gideon_cd.lm.batch import DEFAULT_BATCH_SIZE, plan_many

    loaded = metadata.loaded(model, tokenizer)
    result: dict[str, Any] = {"n": len(records)}
    was_training = model.training
    model.eval()
    try:
        tasks = [record_task(record) for record in records]
        for mode in modes:
            extra = {"max_new_tokens": free_max_new_tokens} if mode == Mode.FREE and free_max_new_tokens else {}
            outcomes = plan_many(
                tasks, loaded, mode, batch_size=batch_size or DEFAULT_BATCH_SIZE, max_steps=max_steps, **extra
            )
            statuses: dict[str, int] = {}
            for outcome in outcomes:
                statuses[outcome.status] = statuses.get(outcome.status, 0) + 1
            valid = sum(bool(outcome.report.valid) for outcome in outcomes)
            result[f"{mode}_valid"] = valid / len(records) if records else 0.0
            result[f"{mode}_statuses"] = statuses
    finally:
        model.train(was_training)
    return result


def _callbacks(
    log: JsonlLog, validity_records, tokenizer, cfg: TrainConfig, metadata: ModelMetadata, free_max_new_tokens: int
):
    from transformers import TrainerCallback

    class LogCallback(TrainerCallback):
        """Every Trainer log entry (loss, learning rate, eval loss) into the JSON-lines log."""

        def on_log(self, args, state, control, logs=None, **kwargs):
            if state.is_world_process_zero and logs:
                log.write("log", **{"step": state.global_step, "epoch": state.epoch, **logs})

    class ValidityCallback(TrainerCallback):
        """After each evaluation: planning validity on a fixed validation sample, free and state modes."""

        last_step = -1

        def on_evaluate(self, args, state, control, metrics=None, model=None, **kwargs):
            if not state.is_world_process_zero or model is None or state.global_step == self.last_step:
                return
            self.last_step = state.global_step
            entry: dict[str, Any] = {"step": state.global_step, "epoch": state.epoch}
            if metrics and "eval_loss" in metrics:
                entry["val_loss"] = metrics["eval_loss"]
            if validity_records and cfg.validity_modes:
                started = time.perf_counter()
                entry.update(
                    measure_validity(
                        model,
                        tokenizer,
                        validity_records,
                        metadata,
                        cfg.validity_modes,
                        cfg.validity_max_steps,
                        free_max_new_tokens,
                    )
                )
                entry["seconds"] = round(time.perf_counter() - started, 2)
            log.write("validity", **entry)
            summary = ", ".join(f"{m} {entry[f'{m}_valid']:.0%}" for m in cfg.validity_modes if f"{m}_valid" in entry)
            loss = f"val loss {entry['val_loss']:.4f}" if "val_loss" in entry else "no val loss"
            print(f"[validity] step {state.global_step}: {loss}; valid plans: {summary or 'not measured'}", flush=True)

    return [LogCallback(), ValidityCallback()]


# ----------------------------------------------------------------------------- model and tokenizer


def pddl_names(records: Iterable[dict[str, Any]]) -> set[str]:
    """Domain, action, predicate and object names of the records' tasks (whole tokens for a scratch tokenizer)."""
    names: set[str] = set()
    seen_domains: set[str] = set()
    for record in records:
        task = record_task(record)
        names.update(task.objects)
        if record["instruction"] not in seen_domains:
            seen_domains.add(record["instruction"])
            names.add(task.domain_name)
            names.update(a.name for a in task.actions)
            names.update(task.predicates)
            names.update(task.domain_constants)
    return names


def _prepare_base(cfg: TrainConfig, train_texts: Sequence[str], names: Iterable[str] = ()):
    """(model, tokenizer) to train: a fresh scratch model, or a checkpoint (optionally with LoRA)."""
    from transformers import AutoModelForCausalLM, AutoTokenizer, Qwen2ForCausalLM

    if is_scratch_size(cfg.base):
        from gideon_cd.lm.tokenizer import reload_tokenizer, train_tokenizer

        tok_dir = cfg.out / TOKENIZER_DIR
        if cfg.resume and tok_dir.is_dir():
            tokenizer = AutoTokenizer.from_pretrained(tok_dir)
        else:
            trained = train_tokenizer(train_texts, vocab_size=cfg.vocab_size, names=names)
            config = build_scratch_config(cfg.base, trained)
            # Train on the tokenizer exactly as AutoTokenizer will load it beside the model.
            _save_atomically(lambda tmp: reload_tokenizer(trained, config, tmp), tok_dir)
            tokenizer = AutoTokenizer.from_pretrained(tok_dir)
        import torch

        torch.manual_seed(cfg.seed)
        model = Qwen2ForCausalLM(build_scratch_config(cfg.base, tokenizer))
        return model, tokenizer
    try:
        tokenizer = AutoTokenizer.from_pretrained(cfg.base)
        model = AutoModelForCausalLM.from_pretrained(cfg.base, dtype="float32")
    except (OSError, ValueError) as err:
        raise ModelError(f"cannot load base model {cfg.base!r}: {err}") from None
    if tokenizer.eos_token_id is None:
        raise ModelError(f"the tokenizer of {cfg.base!r} has no EOS token; a plan needs one to end")
    if cfg.lora:
        try:
            from peft import LoraConfig, get_peft_model
        except ImportError:
            raise ConfigError("--lora needs peft: pip install 'gideon-cd[lora]'") from None
        lora = LoraConfig(
            task_type="CAUSAL_LM",
            r=cfg.lora_r,
            lora_alpha=cfg.lora_alpha,
            lora_dropout=cfg.lora_dropout,
            target_modules="all-linear",
        )
        model = get_peft_model(model, lora)
    return model, tokenizer


def _save_atomically(save, target: Path) -> None:
    """Run ``save(tmp_dir)`` and move the result to ``target`` so it is never half written."""
    with atomic_directory(target) as tmp:
        save(tmp)


def _on_gpu() -> bool:
    import torch

    return torch.cuda.is_available()


def _precision_flags(precision: str) -> dict[str, bool]:
    import torch

    if precision == "auto":
        if not torch.cuda.is_available():
            return {"bf16": False, "fp16": False}
        precision = "bf16" if torch.cuda.is_bf16_supported() else "fp16"
    return {"bf16": precision == "bf16", "fp16": precision == "fp16"}


def _save_final(model, tokenizer, cfg: TrainConfig, metadata: ModelMetadata) -> None:
    """Write the trained model, its tokenizer and its planning metadata into ``cfg.out``."""
    import torch

    if cfg.lora:
        model = model.merge_and_unload()
    metadata.write(model.config)
    model.config.use_cache = True  # the Trainer turns the KV cache off; planning wants it
    if cfg.save_dtype != "auto":
        model = model.to(getattr(torch, cfg.save_dtype))
    final = cfg.out / ".final"

    def save(tmp: Path) -> None:
        model.save_pretrained(tmp)
        tokenizer.save_pretrained(tmp)

    _save_atomically(save, final)
    for item in final.iterdir():
        os.replace(item, cfg.out / item.name)
    final.rmdir()


def count_parameters(model) -> int:
    return sum(p.numel() for p in model.parameters())


# ----------------------------------------------------------------------------- training


def train(config: TrainConfig) -> TrainSummary:
    """Train ``config.base`` on ``config.data`` and save a plan-ready model to ``config.out``."""
    cfg = config.resolved()
    if cfg.threads:
        import torch

        torch.set_num_threads(cfg.threads)
    from transformers import Trainer, TrainingArguments
    from transformers.trainer_utils import get_last_checkpoint

    splits = load_dataset_dir(cfg.data)
    train_records = splits["train"]
    if cfg.max_train_samples is not None:
        train_records = train_records[: cfg.max_train_samples]
    val_records = splits.get("val", [])
    own = own_domains(train_records) if cfg.canonical_names else {}
    if cfg.canonical_names:
        train_records = [canonical_record(r, own) for r in train_records]
        val_records = [canonical_record(r, own) for r in val_records]

    cfg.out.mkdir(parents=True, exist_ok=True)
    ckpt_dir = cfg.out / CHECKPOINT_DIR
    last = get_last_checkpoint(str(ckpt_dir)) if ckpt_dir.is_dir() else None
    if last and not cfg.resume:
        raise GideonError(f"{ckpt_dir} holds checkpoints; pass --resume to continue, or choose another --out")
    log = JsonlLog(cfg.out / LOG_NAME)
    if not cfg.resume:
        log.path.unlink(missing_ok=True)

    domains = sorted({record_domain(r) for r in train_records})
    constants = None if cfg.prompt_format == "gideon" else domain_constant_facts(train_records)
    # the names before spreading: their headroom already holds every spread index
    names = pddl_names(train_records) if is_scratch_size(cfg.base) and not cfg.resume else ()
    if cfg.spread_indices:
        train_records = train_records + spread_indices(train_records, random.Random(cfg.seed))
    checked = pruning_check([*val_records, *train_records], cfg.prompt_format)  # val first, train fills in
    metadata = ModelMetadata(cfg.prompt_format, tuple(domains), cfg.canonical_names, constants, own, checked)
    train_prompts, train_answers, _ = record_samples(train_records, cfg.prompt_format, constants)
    val_prompts, val_answers, val_owners = record_samples(val_records, cfg.prompt_format, constants)

    texts = [p + a for p, a in zip(train_prompts, train_answers)]
    model, tokenizer = _prepare_base(cfg, texts, names)
    base_model = model.get_base_model() if cfg.lora else model
    metadata.write(base_model.config)

    train_split = encode_split(tokenizer, train_prompts, train_answers, cfg.cutoff)
    val_split = encode_split(tokenizer, val_prompts, val_answers, cfg.cutoff)
    if not train_split.samples:
        raise GideonError(f"every training sample is longer than the cut-off of {cfg.cutoff} tokens")
    dropped = {"train": train_split.dropped_too_long, "val": val_split.dropped_too_long}
    unmasked = {}
    if cfg.constrained_loss:
        for name, split, records in (("train", train_split, train_records), ("val", val_split, val_records)):
            unmasked[name] = attach_allowed(tokenizer, split, record_roots(records, cfg.prompt_format))
    log.write(
        "data",
        train_records=len(train_records),
        train_samples=len(train_split.samples),
        val_records=len(val_records),
        val_samples=len(val_split.samples),
        dropped_too_long=dropped,
        cutoff=cfg.cutoff,
        longest_sample=max(train_split.max_length, val_split.max_length),
        prompt_format=cfg.prompt_format,
        domains=domains,
        canonical_names=cfg.canonical_names,
        constrained_loss=cfg.constrained_loss,
        unmasked_samples=unmasked,
        vocab=len(tokenizer),
        parameters=count_parameters(base_model),
        resume=bool(cfg.resume and last),
    )
    print(
        f"[data] {len(train_split.samples)} train / {len(val_split.samples)} val samples; dropped as longer than "
        f"{cfg.cutoff} tokens: {dropped['train']} train, {dropped['val']} val; "
        f"{count_parameters(base_model):,} parameters, vocabulary {len(tokenizer)}",
        flush=True,
    )

    longest_answer = max(len(s["input_ids"]) - s["labels"].count(IGNORE_INDEX) for s in train_split.samples)
    valid_pool = [val_records[i] for i in sorted({val_owners[k] for k in val_split.kept})]
    validity_records = random.Random(cfg.seed).sample(valid_pool, min(cfg.validity_sample, len(valid_pool)))
    has_val = bool(val_split.samples)
    strategy = "steps" if cfg.eval_steps else "epoch"
    steps_per_epoch = math.ceil(len(train_split.samples) / (cfg.batch_size * cfg.grad_accum))
    args = TrainingArguments(
        output_dir=str(ckpt_dir),
        num_train_epochs=cfg.epochs,
        max_steps=cfg.max_steps if cfg.max_steps else -1,
        learning_rate=cfg.learning_rate,
        lr_scheduler_type="cosine",
        warmup_steps=_warmup_steps(cfg, steps_per_epoch),
        weight_decay=cfg.weight_decay,
        per_device_train_batch_size=cfg.batch_size,
        per_device_eval_batch_size=cfg.batch_size,
        gradient_accumulation_steps=cfg.grad_accum,
        eval_strategy=strategy if has_val or validity_records else "no",
        eval_steps=cfg.eval_steps,
        save_strategy="steps" if cfg.save_steps or cfg.eval_steps else "epoch",
        save_steps=cfg.save_steps or cfg.eval_steps or 500,
        save_total_limit=2,
        logging_steps=cfg.logging_steps,
        report_to=[],
        seed=cfg.seed,
        data_seed=cfg.seed,
        remove_unused_columns=False,
        dataloader_num_workers=0,
        train_sampling_strategy="group_by_length" if cfg.group_by_length else "random",
        dataloader_pin_memory=_on_gpu(),
        disable_tqdm=False,
        **_precision_flags(cfg.precision),
    )
    eval_samples = val_split.samples or train_split.samples[:1]
    trainer_class = constrained_loss_trainer() if cfg.constrained_loss else Trainer
    vocab_width = base_model.config.vocab_size if cfg.constrained_loss else None
    trainer = trainer_class(
        model=model,
        args=args,
        train_dataset=train_split.samples,
        eval_dataset=eval_samples,
        data_collator=PadCollator(pad_token_id(tokenizer), vocab_width),
        callbacks=_callbacks(log, validity_records, tokenizer, cfg, metadata, 2 * longest_answer + 16),
        processing_class=tokenizer,
    )
    started = time.perf_counter()
    try:
        trainer.train(resume_from_checkpoint=last if cfg.resume and last else None)
    except KeyboardInterrupt:
        log.write("interrupted", step=trainer.state.global_step)
        raise GideonError(
            f"training interrupted at step {trainer.state.global_step}; rerun with --resume to continue "
            f"from the last checkpoint in {ckpt_dir}"
        ) from None
    seconds = time.perf_counter() - started
    metrics = trainer.evaluate()  # the final model's val loss and validity (skipped if just measured)
    validity = [e for e in log.read() if e["event"] == "validity"]
    final = validity[-1] if validity else {}
    _save_final(trainer.model, tokenizer, cfg, metadata)
    summary = TrainSummary(
        out=str(cfg.out),
        base=cfg.base,
        prompt_format=cfg.prompt_format,
        domains=domains,
        train_samples=len(train_split.samples),
        val_samples=len(val_split.samples),
        dropped_too_long=dropped,
        steps=trainer.state.global_step,
        epochs=float(trainer.state.epoch or 0.0),
        train_seconds=round(seconds, 1),
        final_val_loss=metrics.get("eval_loss") if has_val else None,
        validity={k: v for k, v in final.items() if k.endswith("_valid")},
        parameters=count_parameters(base_model),
        config={k: str(v) if isinstance(v, Path) else v for k, v in asdict(cfg).items()},
    )
    atomic_write_json(cfg.out / SUMMARY_NAME, asdict(summary))
    log.write("done", **{k: v for k, v in asdict(summary).items() if k != "config"})
    return summary


def _warmup_steps(cfg: TrainConfig, steps_per_epoch: int) -> int:
    total = cfg.max_steps or math.ceil(steps_per_epoch * cfg.epochs)
    return int(total * (cfg.warmup_ratio or 0.0))
