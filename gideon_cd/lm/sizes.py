"""Named sizes of Qwen2-architecture models trained from scratch (``--base tiny`` etc.).

The sizes are small on purpose: they train on a laptop CPU in minutes, which is
enough for a planning domain because the state constraint of ``plan()`` already
guarantees executability; the model only has to learn which applicable action
leads towards the goal.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class ModelSize:
    """Shape of a from-scratch Qwen2 model."""

    hidden_size: int
    num_hidden_layers: int
    num_attention_heads: int
    num_key_value_heads: int
    intermediate_size: int
    vocab_size: int  # the BPE target size; the trained tokenizer may end up smaller
    max_position_embeddings: int = 2048


MODEL_SIZES: dict[str, ModelSize] = {
    "tiny": ModelSize(64, 2, 4, 2, 192, 1024),
    "small": ModelSize(128, 4, 4, 2, 384, 1024),
    "medium": ModelSize(192, 6, 6, 2, 576, 1024),
    "large": ModelSize(256, 6, 8, 4, 768, 2048),
    "deep": ModelSize(192, 12, 6, 2, 576, 1024),  # medium's width, twice its layers
}


def is_scratch_size(base: str) -> bool:
    """True when ``base`` names a from-scratch size rather than a checkpoint."""
    return base in MODEL_SIZES


def build_scratch_config(size: str, tokenizer):
    """A ``Qwen2Config`` of the named size for ``tokenizer`` (its vocabulary and special ids)."""
    from transformers import Qwen2Config

    shape = asdict(MODEL_SIZES[size])
    shape["vocab_size"] = len(tokenizer)
    return Qwen2Config(
        **shape,
        tie_word_embeddings=True,
        eos_token_id=tokenizer.eos_token_id,
        pad_token_id=tokenizer.pad_token_id,
        bos_token_id=None,
        use_cache=True,
    )
