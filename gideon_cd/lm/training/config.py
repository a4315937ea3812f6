"""What one training run is asked (:class:`TrainConfig`, with defaults per kind of base) and what it did
(:class:`TrainSummary`), and the names of what it writes into the model folder."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from gideon_cd.decoding.modes import Mode, check_mode
from gideon_cd.errors import ConfigError, GideonError
from gideon_cd.lm.prompts import PROMPT_FORMATS
from gideon_cd.lm.sizes import MODEL_SIZES, is_scratch_size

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
    unaided_weight: float = 0.0  # with constrained_loss: plus this times the full-vocabulary cross-entropy
    unaided_domains: tuple[str, ...] = ()  # the domains whose samples the unaided term counts (empty: every one)
    spread_indices: bool = False  # add a copy of each record with its object indices redrawn (spread_indices)
    stop_at: float | None = None  # a time.time() after which training ends at the next step, saved as at its end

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

    def _check_unaided(self) -> None:
        """The unaided term's options: a weight of at least 0, on the constrained loss, before any domains."""
        if self.unaided_weight < 0:
            raise ConfigError("unaided_weight must be at least 0")
        if self.unaided_weight and not self.constrained_loss:
            raise ConfigError("--unaided-weight adds to --constrained-loss; without it the loss is already unaided")
        if self.unaided_domains and not self.unaided_weight:
            raise ConfigError("--unaided-domains says where --unaided-weight counts; give a weight above 0")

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
        self._check_unaided()
        for mode in self.validity_modes:
            try:
                check_mode(mode)
            except GideonError as exc:
                raise ConfigError(f"validity checks: {exc.message}") from None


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
