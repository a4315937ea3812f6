"""``gideon-cd train``: fine-tune a causal LM, or train a small Qwen2 from scratch, on a plan dataset."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gideon_cd.lm.prompts import PROMPT_FORMATS


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "train",
        help="train a plan-writing model on an Alpaca dataset",
        description=(
            "Train on DIR/dataset/{train,val}.json. BASE is a checkpoint folder or hub id (fine-tuning with the "
            "paper's defaults: 4 epochs, lr 5e-5, cosine, batch 1, grad-accum 8, cut-off 3096, gideon prompt) "
            "or a size name (tiny, small, medium) for a Qwen2 model trained from scratch with its own BPE "
            "tokenizer (CPU defaults: lr 2e-3, batch 16, cut-off 1024, compact prompt; --prompt-format step trains "
            "a model that is asked for one action at a time from the current state). Multi-GPU: "
            "accelerate launch -m gideon_cd.cli train ... or torchrun --nproc-per-node N -m gideon_cd.cli train ..."
        ),
    )
    p.add_argument("--data", type=Path, required=True, help="dataset folder with train.json (and val.json)")
    p.add_argument("--base", required=True, help="checkpoint folder, hub id, or tiny/small/medium")
    p.add_argument("--out", type=Path, required=True, help="model folder to write (checkpoints go under it)")
    p.add_argument("--max-steps", type=int, help="stop after this many optimizer steps (overrides --epochs)")
    p.add_argument("--epochs", type=float)
    p.add_argument("--lr", "--learning-rate", dest="learning_rate", type=float)
    p.add_argument("--batch-size", type=int, help="per-device batch size")
    p.add_argument("--grad-accum", type=int, help="gradient accumulation steps")
    p.add_argument("--cutoff", type=int, help="longest sample in tokens; longer ones are dropped and counted")
    p.add_argument("--prompt-format", choices=PROMPT_FORMATS)
    p.add_argument("--warmup-ratio", type=float)
    p.add_argument("--weight-decay", type=float, default=0.0)
    p.add_argument("--vocab-size", type=int, help="BPE vocabulary size for from-scratch models")
    p.add_argument("--lora", action="store_true", help="train LoRA adapters (peft), merged into the saved model")
    p.add_argument("--lora-r", type=int, default=16)
    p.add_argument("--lora-alpha", type=int, default=32)
    p.add_argument("--resume", action="store_true", help="continue from the last checkpoint in OUT/checkpoints")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-steps", type=int, help="evaluate (and checkpoint) every N steps instead of each epoch")
    p.add_argument("--save-steps", type=int, help="checkpoint every N steps instead of each epoch")
    p.add_argument("--validity-sample", type=int, default=8, help="val problems planned at each evaluation")
    p.add_argument("--validity-modes", default="free,state", help="comma-separated planning modes to measure")
    p.add_argument("--validity-max-steps", type=int, default=200)
    p.add_argument("--precision", choices=("auto", "fp32", "fp16", "bf16"), default="auto")
    p.add_argument("--save-dtype", choices=("auto", "float32", "float16", "bfloat16"), default="auto")
    p.add_argument("--max-train-samples", type=int, help="use only the first N training records")
    p.add_argument("--logging-steps", type=int, default=10)
    p.add_argument("--group-by-length", action="store_true", help="batch samples of similar length (less padding)")
    p.add_argument("--threads", type=int, help="CPU threads for torch (1 is fastest on a busy shared machine)")
    p.add_argument("--json", action="store_true", help="print the run summary as JSON")
    return p


def run(args: argparse.Namespace) -> int:
    from gideon_cd.lm.training import TrainConfig, train

    config = TrainConfig(
        data=args.data,
        base=args.base,
        out=args.out,
        max_steps=args.max_steps,
        epochs=args.epochs,
        learning_rate=args.learning_rate,
        batch_size=args.batch_size,
        grad_accum=args.grad_accum,
        cutoff=args.cutoff,
        prompt_format=args.prompt_format,
        warmup_ratio=args.warmup_ratio,
        weight_decay=args.weight_decay,
        lora=args.lora,
        lora_r=args.lora_r,
        lora_alpha=args.lora_alpha,
        resume=args.resume,
        seed=args.seed,
        vocab_size=args.vocab_size,
        eval_steps=args.eval_steps,
        save_steps=args.save_steps,
        validity_sample=args.validity_sample,
        validity_modes=tuple(m for m in args.validity_modes.split(",") if m),
        validity_max_steps=args.validity_max_steps,
        precision=args.precision,
        save_dtype=args.save_dtype,
        max_train_samples=args.max_train_samples,
        logging_steps=args.logging_steps,
        group_by_length=args.group_by_length,
        threads=args.threads,
    )
    summary = train(config)
    if args.json:
        from dataclasses import asdict

        print(json.dumps(asdict(summary), indent=2))
    else:
        validity = ", ".join(f"{k} {v:.0%}" for k, v in summary.validity.items()) or "not measured"
        loss = f"{summary.final_val_loss:.4f}" if summary.final_val_loss is not None else "n/a"
        print(
            f"trained {summary.base} for {summary.steps} steps ({summary.epochs:.2f} epochs, "
            f"{summary.train_seconds:.0f} s) on {summary.train_samples} samples; val loss {loss}; "
            f"validation validity: {validity}; saved to {summary.out}"
        )
    return 0
