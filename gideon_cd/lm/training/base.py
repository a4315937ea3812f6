"""The model and tokenizer a run starts from, and how the trained model is saved."""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path

from gideon_cd.data.storage import atomic_directory
from gideon_cd.errors import ConfigError, ModelError
from gideon_cd.lm.sizes import build_scratch_config, is_scratch_size
from gideon_cd.lm.training.config import TOKENIZER_DIR, TrainConfig
from gideon_cd.lm.training.metadata import ModelMetadata


def prepare_base(cfg: TrainConfig, train_texts: Sequence[str], names: Iterable[str] = ()):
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


def on_gpu() -> bool:
    import torch

    return torch.cuda.is_available()


def precision_flags(precision: str) -> dict[str, bool]:
    import torch

    if precision == "auto":
        if not torch.cuda.is_available():
            return {"bf16": False, "fp16": False}
        precision = "bf16" if torch.cuda.is_bf16_supported() else "fp16"
    return {"bf16": precision == "bf16", "fp16": precision == "fp16"}


def save_final(model, tokenizer, cfg: TrainConfig, metadata: ModelMetadata) -> None:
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
