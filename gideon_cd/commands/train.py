"""``gideon-cd train``: fine-tune a causal LM, or train a small Qwen2 from scratch, on a plan dataset."""

from __future__ import annotations

import argparse
import json
from dataclasses import fields
from pathlib import Path

from gideon_cd.lm.prompts import PROMPT_FORMATS
from gideon_cd.lm.training import TrainConfig

DESCRIPTION = (
    "Train on DIR/dataset/{train,val}.json. BASE is a checkpoint folder or hub id (fine-tuning with the "
    "paper's defaults: 4 epochs, lr 5e-5, cosine, batch 1, grad-accum 8, cut-off 3096, gideon prompt) "
    "or a size name (tiny, small, medium) for a Qwen2 model trained from scratch with its own BPE "
    "tokenizer (CPU defaults: lr 2e-3, batch 16, cut-off 1024, compact prompt; --prompt-format step trains "
    "a model that is asked for one action at a time from the current state, helpful: the same with the "
    "state's helpful actions of a relaxed plan in the prompt, ranked: those actions alone, each with its "
    "change in h_FF, lowest first, ranked-todo: ranked with the unmet goals before them, ranked-best: "
    "ranked-todo with only the actions of the lowest change). Multi-GPU: "
    "accelerate launch -m gideon_cd.cli train ... or torchrun --nproc-per-node N -m gideon_cd.cli train ..."
)


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("train", help="train a plan-writing model on an Alpaca dataset", description=DESCRIPTION)
    p.add_argument("--data", type=Path, required=True, help="dataset folder with train.json (and val.json)")
    p.add_argument("--base", required=True, help="checkpoint folder, hub id, or tiny/small/medium")
    p.add_argument("--out", type=Path, required=True, help="model folder to write (checkpoints go under it)")
    p.add_argument("--json", action="store_true", help="print the run summary as JSON")
    # Every option of the groups is the TrainConfig field of the same name; left out, the field's default holds.
    _schedule_options(_options_of(p.add_argument_group("schedule")))
    _model_options(_options_of(p.add_argument_group("model")))
    _evaluation_options(_options_of(p.add_argument_group("evaluation and checkpoints")))
    _sample_options(_options_of(p.add_argument_group("samples")))
    return p


def _schedule_options(option) -> None:
    """How long and how fast a run trains, and on what."""
    option("--max-steps", type=int, help="stop after this many optimizer steps (overrides --epochs)")
    option("--epochs", type=float)
    option("--lr", "--learning-rate", dest="learning_rate", type=float)
    option("--batch-size", type=int, help="per-device batch size")
    option("--grad-accum", type=int, help="gradient accumulation steps")
    option("--warmup-ratio", type=float)
    option("--weight-decay", type=float)
    option("--seed", type=int)
    option("--precision", choices=("auto", "fp32", "fp16", "bf16"))
    option("--threads", type=int, help="CPU threads for torch (1 is fastest on a busy shared machine)")


def _model_options(option) -> None:
    """The model trained and the one saved."""
    option("--vocab-size", type=int, help="BPE vocabulary size for from-scratch models")
    option("--lora", action="store_true", help="train LoRA adapters (peft), merged into the saved model")
    option("--lora-r", type=int)
    option("--lora-alpha", type=int)
    option("--save-dtype", choices=("auto", "float32", "float16", "bfloat16"))


def _evaluation_options(option) -> None:
    """When a run evaluates, measures planning validity, logs and checkpoints, and resuming from one."""
    option("--resume", action="store_true", help="continue from the last checkpoint in OUT/checkpoints")
    option("--eval-steps", type=int, help="evaluate (and checkpoint) every N steps instead of each epoch")
    option("--save-steps", type=int, help="checkpoint every N steps instead of each epoch")
    option("--logging-steps", type=int)
    option("--validity-sample", type=int, help="val problems planned at each evaluation")
    option("--validity-modes", type=_names, help="comma-separated planning modes to measure ('' for none)")
    option("--validity-max-steps", type=int)


def _sample_options(option) -> None:
    """What the samples are made of: prompt format, names, length, and the loss over them."""
    option("--prompt-format", choices=PROMPT_FORMATS)
    option("--cutoff", type=int, help="longest sample in tokens; longer ones are dropped and counted")
    option("--max-train-samples", type=int, help="use only the first N training records")
    option("--group-by-length", action="store_true", help="batch samples of similar length (less padding)")
    option(
        "--canonical-names",
        action=argparse.BooleanOptionalAction,
        help="train on the bundled domains' names and canonical object names, as plan() then prompts the model "
        "(default: on for the from-scratch sizes, off for checkpoints)",
    )
    option(
        "--constrained-loss",
        action="store_true",
        help="compute the loss over the tokens the state constraint allows at each answer position only, "
        "as planning in state mode will mask them (from scratch it learned best here at --lr 5e-4, batch 32)",
    )
    option(
        "--unaided-weight",
        type=float,
        help="with --constrained-loss: add this weight times the ordinary cross-entropy over the whole "
        "vocabulary on the answer tokens, so the model also writes applicable actions unaided (free and "
        "grammar modes); 0 trains the constrained loss alone",
    )
    option(
        "--unaided-domains",
        type=_names,
        help="comma-separated domains (as the dataset names them) whose samples the --unaided-weight term counts; "
        "the others train the constrained loss alone ('' for every domain)",
    )
    option(
        "--spread-indices",
        action="store_true",
        help="add a copy of each training record with its object indices redrawn in order up to 3x the largest, "
        "so the names of larger problems than training are trained too",
    )


def _names(text: str) -> tuple[str, ...]:
    return tuple(name.strip() for name in text.split(",") if name.strip())


def _options_of(parser):
    """``add_argument`` for TrainConfig fields: absent unless given, and the help says the field's default."""
    defaults = {f.name: f.default for f in fields(TrainConfig)}

    def option(*flags: str, **kwargs) -> None:
        dest = kwargs.get("dest") or flags[0].lstrip("-").replace("-", "_")
        default = defaults[dest]  # a KeyError here is an option that is no TrainConfig field
        if default is not None and kwargs.get("action") != "store_true":
            shown = ",".join(default) if isinstance(default, tuple) else default
            kwargs["help"] = f"{kwargs.get('help', '')} (default {shown})".lstrip()
        parser.add_argument(*flags, default=argparse.SUPPRESS, **kwargs)

    return option


def train_config(args: argparse.Namespace) -> TrainConfig:
    """The one place a TrainConfig is made from the command line: each option sets the field of its name."""
    names = {f.name for f in fields(TrainConfig)}
    return TrainConfig(**{name: value for name, value in vars(args).items() if name in names})


def run(args: argparse.Namespace) -> int:
    from gideon_cd.lm.training import train

    config = train_config(args)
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
