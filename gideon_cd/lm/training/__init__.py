"""Fine-tuning and from-scratch training of plan-writing language models.

Built on the plain transformers ``Trainer`` so that ``accelerate launch`` and
``torchrun`` scale it to several GPUs or nodes without changes. The base is a
local checkpoint directory or hub id of any causal LM, or a named size
(:mod:`gideon_cd.lm.sizes`) for a Qwen2 model trained from scratch with a BPE
tokenizer trained on the dataset (:mod:`gideon_cd.lm.tokenizer`).

Samples are built with :mod:`gideon_cd.lm.prompts` (the one prompt definition that
``plan()`` uses too; :mod:`.records`); the loss covers the plan tokens and EOS only, and with
``constrained_loss`` only the choice among the tokens the state constraint allows at each
of them (:mod:`.encoding`). Samples longer than the cut-off are dropped whole and counted.
After each evaluation (each epoch by default) a callback plans a fixed sample of validation
problems in free and state modes and appends the validity to ``MODEL_DIR/training_log.jsonl``
beside the losses, so validity can be drawn against training steps (:mod:`.validity`). The
output directory records the prompt format and the domains in ``config.json``
(:mod:`.metadata`) and needs nothing else to plan with.

With ``canonical_names`` (the default for from-scratch models) every record is first
rewritten into the names of the bundled domain it is a copy of, with canonical object
names (:func:`gideon_cd.pddl.matching.canonical_task`), as ``plan()`` rewrites a problem
for such a model (:mod:`gideon_cd.lm.recognition`): the model, and the tokenizer trained
for it, see only canonical names, whatever names the data used. A record of a domain
that is not bundled keeps its own names. The compact and step formats also record, per
domain, the static facts all training problems share (``gideon_constant_facts``), which
their prompts leave out (:mod:`gideon_cd.lm.prompts`).

The modules: :mod:`.config` (what a run is asked and reports), :mod:`.records`, :mod:`.metadata`,
:mod:`.encoding`, :mod:`.validity`, :mod:`.base` (the model a run starts from and how it is
saved) and :mod:`.run` (:func:`train`). Every public name imports from this package.
"""

from __future__ import annotations

from gideon_cd.lm.training.base import count_parameters
from gideon_cd.lm.training.config import (
    CHECKPOINT_DEFAULTS,
    CHECKPOINT_DIR,
    LOG_NAME,
    SCRATCH_DEFAULTS,
    SUMMARY_NAME,
    TOKENIZER_DIR,
    TrainConfig,
    TrainSummary,
)
from gideon_cd.lm.training.encoding import (
    IGNORE_INDEX,
    EncodedSplit,
    PadCollator,
    SampleRoot,
    allowed_answer_scores,
    attach_allowed,
    constrained_loss_trainer,
    encode_sample,
    encode_split,
    record_roots,
)
from gideon_cd.lm.training.metadata import (
    PRUNING_CHECK_PROBLEMS,
    PRUNING_CHECK_STEPS,
    ModelMetadata,
    length_check,
    pruning_check,
)
from gideon_cd.lm.training.records import (
    ConstantFacts,
    canonical_record,
    domain_constant_facts,
    load_dataset_dir,
    load_split,
    own_domains,
    pddl_names,
    record_domain,
    record_prompt,
    record_samples,
    record_task,
    spread_indices,
)
from gideon_cd.lm.training.run import train
from gideon_cd.lm.training.validity import JsonlLog, measure_validity

__all__ = [
    "CHECKPOINT_DEFAULTS",
    "CHECKPOINT_DIR",
    "ConstantFacts",
    "EncodedSplit",
    "IGNORE_INDEX",
    "JsonlLog",
    "LOG_NAME",
    "ModelMetadata",
    "PRUNING_CHECK_PROBLEMS",
    "PRUNING_CHECK_STEPS",
    "PadCollator",
    "SCRATCH_DEFAULTS",
    "SUMMARY_NAME",
    "SampleRoot",
    "TOKENIZER_DIR",
    "TrainConfig",
    "TrainSummary",
    "allowed_answer_scores",
    "attach_allowed",
    "canonical_record",
    "constrained_loss_trainer",
    "count_parameters",
    "domain_constant_facts",
    "encode_sample",
    "encode_split",
    "length_check",
    "load_dataset_dir",
    "load_split",
    "measure_validity",
    "own_domains",
    "pddl_names",
    "pruning_check",
    "record_domain",
    "record_prompt",
    "record_roots",
    "record_samples",
    "record_task",
    "spread_indices",
    "train",
]
