"""One training run, on the plain transformers ``Trainer``: records to samples, the base, the loop, the summary.

The ``Trainer`` lets ``accelerate launch`` and ``torchrun`` scale a run to several GPUs or
nodes without changes. A run resumes from its last checkpoint with ``resume``; interrupted,
it says so and how to go on.
"""

from __future__ import annotations

import math
import random
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from gideon_cd.data.storage import atomic_write_json
from gideon_cd.errors import GideonError
from gideon_cd.lm.loading import pad_token_id
from gideon_cd.lm.sizes import is_scratch_size
from gideon_cd.lm.training.base import count_parameters, on_gpu, precision_flags, prepare_base, save_final
from gideon_cd.lm.training.config import CHECKPOINT_DIR, LOG_NAME, SUMMARY_NAME, TrainConfig, TrainSummary
from gideon_cd.lm.training.encoding import (
    IGNORE_INDEX,
    EncodedSplit,
    PadCollator,
    attach_allowed,
    constrained_loss_trainer,
    encode_split,
    mark_unaided,
    record_roots,
)
from gideon_cd.lm.training.metadata import ModelMetadata, length_check, pruning_check
from gideon_cd.lm.training.records import (
    ConstantFacts,
    canonical_record,
    domain_constant_facts,
    load_dataset_dir,
    own_domains,
    pddl_names,
    record_domain,
    record_samples,
    spread_indices,
)
from gideon_cd.lm.training.validity import JsonlLog, training_callbacks


@dataclass
class RunData:
    """A run's records and their samples (prompts, answers, and for validation each sample's record)."""

    train_records: list[dict[str, Any]]
    val_records: list[dict[str, Any]]
    domains: list[str]
    constants: ConstantFacts | None
    names: set[str] | tuple[()]  # whole tokens for a scratch tokenizer
    metadata: ModelMetadata
    train_samples: tuple[list[str], list[str], list[int]]
    val_samples: tuple[list[str], list[str], list[int]]


@dataclass
class Encoded:
    """A run's samples as tokens, what was dropped (too long) or left unmasked (constrained loss), and how
    many samples the unaided term counts where ``unaided_domains`` limits it (:func:`mark_unaided`)."""

    train: EncodedSplit
    val: EncodedSplit
    dropped: dict[str, int]
    unmasked: dict[str, int]
    unaided: dict[str, int]


def train(config: TrainConfig) -> TrainSummary:
    """Train ``config.base`` on ``config.data`` and save a plan-ready model to ``config.out``."""
    cfg = config.resolved()
    if cfg.threads:
        import torch

        torch.set_num_threads(cfg.threads)
    train_records, val_records, own = run_records(cfg)
    cfg.out.mkdir(parents=True, exist_ok=True)
    last = _last_checkpoint(cfg)
    log = JsonlLog(cfg.out / LOG_NAME)
    if not cfg.resume:
        log.path.unlink(missing_ok=True)
    data = run_data(cfg, train_records, val_records, own)
    prompts, answers, _ = data.train_samples
    model, tokenizer = prepare_base(cfg, [p + a for p, a in zip(prompts, answers)], data.names)
    base_model = model.get_base_model() if cfg.lora else model
    data.metadata.write(base_model.config)
    encoded = _encode(cfg, tokenizer, data)
    _log_data(log, cfg, data, encoded, tokenizer, base_model, resumed=bool(cfg.resume and last))
    trainer, has_val = _trainer(cfg, model, tokenizer, data, encoded, log)
    seconds = _run(trainer, log, cfg, last)
    metrics = trainer.evaluate()  # the final model's val loss and validity (skipped if just measured)
    validity = [e for e in log.read() if e["event"] == "validity"]
    final = validity[-1] if validity else {}
    save_final(trainer.model, tokenizer, cfg, data.metadata)
    summary = TrainSummary(
        out=str(cfg.out),
        base=cfg.base,
        prompt_format=cfg.prompt_format,
        domains=data.domains,
        train_samples=len(encoded.train.samples),
        val_samples=len(encoded.val.samples),
        dropped_too_long=encoded.dropped,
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


def run_records(cfg: TrainConfig) -> tuple[list[dict[str, Any]], list[dict[str, Any]], dict[str, str]]:
    """The train and val records of ``cfg.data`` (train capped at ``max_train_samples``), in canonical names
    where the run trains in them, and the domains of theirs that are not bundled (:func:`own_domains`)."""
    splits = load_dataset_dir(cfg.data)
    train_records = splits["train"]
    if cfg.max_train_samples is not None:
        train_records = train_records[: cfg.max_train_samples]
    val_records = splits.get("val", [])
    own = own_domains(train_records) if cfg.canonical_names else {}
    if cfg.canonical_names:
        train_records = [canonical_record(r, own) for r in train_records]
        val_records = [canonical_record(r, own) for r in val_records]
    return train_records, val_records, own


def _last_checkpoint(cfg: TrainConfig) -> str | None:
    """The checkpoint a resumed run continues from; a run that does not resume refuses a folder that has one."""
    from transformers.trainer_utils import get_last_checkpoint

    ckpt_dir = cfg.out / CHECKPOINT_DIR
    last = get_last_checkpoint(str(ckpt_dir)) if ckpt_dir.is_dir() else None
    if last and not cfg.resume:
        raise GideonError(f"{ckpt_dir} holds checkpoints; pass --resume to continue, or choose another --out")
    return last


def run_data(
    cfg: TrainConfig, train_records: list[dict[str, Any]], val_records: list[dict[str, Any]], own: dict[str, str]
) -> RunData:
    """The samples of a run's records, and the metadata the model will record."""
    domains = sorted({record_domain(r) for r in train_records})
    unknown = sorted(set(cfg.unaided_domains) - set(domains))
    if unknown:
        known = ", ".join(domains)
        raise GideonError(f"--unaided-domains names {', '.join(unknown)}, not among the training domains: {known}")
    constants = None if cfg.prompt_format == "gideon" else domain_constant_facts(train_records)
    # the names before spreading: their headroom already holds every spread index
    names = pddl_names(train_records) if is_scratch_size(cfg.base) and not cfg.resume else ()
    if cfg.spread_indices:
        train_records = train_records + spread_indices(train_records, random.Random(cfg.seed))
    checked = pruning_check([*val_records, *train_records], cfg.prompt_format)  # val first, train fills in
    lengths = length_check([*val_records, *train_records])
    metadata = ModelMetadata(cfg.prompt_format, tuple(domains), cfg.canonical_names, constants, own, checked, lengths)
    return RunData(
        train_records,
        val_records,
        domains,
        constants,
        names,
        metadata,
        record_samples(train_records, cfg.prompt_format, constants),
        record_samples(val_records, cfg.prompt_format, constants),
    )


def _encode(cfg: TrainConfig, tokenizer, data: RunData) -> Encoded:
    """Both splits' samples as tokens (with the allowed ids of the constrained loss where it is on)."""
    train_split = encode_split(tokenizer, *data.train_samples[:2], cfg.cutoff)
    val_split = encode_split(tokenizer, *data.val_samples[:2], cfg.cutoff)
    if not train_split.samples:
        raise GideonError(f"every training sample is longer than the cut-off of {cfg.cutoff} tokens")
    dropped = {"train": train_split.dropped_too_long, "val": val_split.dropped_too_long}
    unmasked = {}
    if cfg.constrained_loss:
        for name, split, records in (("train", train_split, data.train_records), ("val", val_split, data.val_records)):
            unmasked[name] = attach_allowed(tokenizer, split, record_roots(records, cfg.prompt_format))
    unaided = {}
    if cfg.unaided_domains:
        for name, split, samples, records in (
            ("train", train_split, data.train_samples, data.train_records),
            ("val", val_split, data.val_samples, data.val_records),
        ):
            unaided[name] = mark_unaided(split, samples[2], records, cfg.unaided_domains)
    return Encoded(train_split, val_split, dropped, unmasked, unaided)


def _log_data(
    log: JsonlLog, cfg: TrainConfig, data: RunData, encoded: Encoded, tokenizer, base_model, resumed: bool
) -> None:
    """The ``data`` event of the training log, and its one-line report."""
    log.write(
        "data",
        train_records=len(data.train_records),
        train_samples=len(encoded.train.samples),
        val_records=len(data.val_records),
        val_samples=len(encoded.val.samples),
        dropped_too_long=encoded.dropped,
        cutoff=cfg.cutoff,
        longest_sample=max(encoded.train.max_length, encoded.val.max_length),
        prompt_format=cfg.prompt_format,
        domains=data.domains,
        canonical_names=cfg.canonical_names,
        constrained_loss=cfg.constrained_loss,
        unaided_weight=cfg.unaided_weight,
        unaided_domains=list(cfg.unaided_domains),
        unaided_samples=encoded.unaided,
        unmasked_samples=encoded.unmasked,
        vocab=len(tokenizer),
        parameters=count_parameters(base_model),
        resume=resumed,
    )
    print(
        f"[data] {len(encoded.train.samples)} train / {len(encoded.val.samples)} val samples; dropped as longer "
        f"than {cfg.cutoff} tokens: {encoded.dropped['train']} train, {encoded.dropped['val']} val; "
        f"{count_parameters(base_model):,} parameters, vocabulary {len(tokenizer)}",
        flush=True,
    )


def _trainer(cfg: TrainConfig, model, tokenizer, data: RunData, encoded: Encoded, log: JsonlLog) -> tuple[Any, bool]:
    """The run's ``Trainer`` (the constrained-loss one where asked), and whether it has validation samples."""
    from transformers import Trainer

    train_split, val_split = encoded.train, encoded.val
    longest_answer = max(len(s["input_ids"]) - s["labels"].count(IGNORE_INDEX) for s in train_split.samples)
    val_owners = data.val_samples[2]
    valid_pool = [data.val_records[i] for i in sorted({val_owners[k] for k in val_split.kept})]
    validity_records = random.Random(cfg.seed).sample(valid_pool, min(cfg.validity_sample, len(valid_pool)))
    has_val = bool(val_split.samples)
    args = _training_arguments(cfg, len(train_split.samples), evaluate=has_val or bool(validity_records))
    trainer_class = constrained_loss_trainer(cfg.unaided_weight) if cfg.constrained_loss else Trainer
    base_model = model.get_base_model() if cfg.lora else model
    vocab_width = base_model.config.vocab_size if cfg.constrained_loss else None
    callbacks = training_callbacks(log, validity_records, tokenizer, cfg, data.metadata, 2 * longest_answer + 16)
    trainer = trainer_class(
        model=model,
        args=args,
        train_dataset=train_split.samples,
        eval_dataset=val_split.samples or train_split.samples[:1],
        data_collator=PadCollator(pad_token_id(tokenizer), vocab_width),
        callbacks=callbacks,
        processing_class=tokenizer,
    )
    return trainer, has_val


def _training_arguments(cfg: TrainConfig, samples: int, evaluate: bool):
    """The ``TrainingArguments`` of a run of ``samples`` training samples (``evaluate``: whether it evaluates)."""
    from transformers import TrainingArguments

    steps_per_epoch = math.ceil(samples / (cfg.batch_size * cfg.grad_accum))
    strategy = "steps" if cfg.eval_steps else "epoch"
    return TrainingArguments(
        output_dir=str(cfg.out / CHECKPOINT_DIR),
        num_train_epochs=cfg.epochs,
        max_steps=cfg.max_steps if cfg.max_steps else -1,
        learning_rate=cfg.learning_rate,
        lr_scheduler_type="cosine",
        warmup_steps=_warmup_steps(cfg, steps_per_epoch),
        weight_decay=cfg.weight_decay,
        per_device_train_batch_size=cfg.batch_size,
        per_device_eval_batch_size=cfg.batch_size,
        gradient_accumulation_steps=cfg.grad_accum,
        eval_strategy=strategy if evaluate else "no",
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
        dataloader_pin_memory=on_gpu(),
        disable_tqdm=False,
        **precision_flags(cfg.precision),
    )


def _run(trainer, log: JsonlLog, cfg: TrainConfig, last: str | None) -> float:
    """Train (from ``last`` where the run resumes); the seconds it took. Interrupted: an error that says how
    to go on."""
    started = time.perf_counter()
    try:
        trainer.train(resume_from_checkpoint=last if cfg.resume and last else None)
    except KeyboardInterrupt:
        log.write("interrupted", step=trainer.state.global_step)
        raise GideonError(
            f"training interrupted at step {trainer.state.global_step}; rerun with --resume to continue "
            f"from the last checkpoint in {cfg.out / CHECKPOINT_DIR}"
        ) from None
    return time.perf_counter() - started


def _warmup_steps(cfg: TrainConfig, steps_per_epoch: int) -> int:
    total = cfg.max_steps or math.ceil(steps_per_epoch * cfg.epochs)
    return int(total * (cfg.warmup_ratio or 0.0))
