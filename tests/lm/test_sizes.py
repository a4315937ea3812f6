"""Named from-scratch model sizes: which bases they are, and the Qwen2 config each gives for a tokenizer."""

from __future__ import annotations

from dataclasses import asdict

import pytest

from gideon_cd.lm.sizes import MODEL_SIZES, build_scratch_config, is_scratch_size
from tests.helpers.tiny_models import build_tokenizer


def test_size_names_are_scratch_bases_and_anything_else_is_a_checkpoint():
    assert all(is_scratch_size(name) for name in ("tiny", "small", "medium"))
    assert not any(is_scratch_size(base) for base in ("Qwen/Qwen2-0.5B", "./runs/model", "Tiny", ""))


@pytest.mark.parametrize("size", ["tiny", "medium"])
def test_the_config_has_the_sizes_shape_and_the_tokenizers_vocabulary_and_ids(size):
    tokenizer = build_tokenizer("char")
    config = build_scratch_config(size, tokenizer)
    shape = asdict(MODEL_SIZES[size])
    for key in ("hidden_size", "num_hidden_layers", "num_attention_heads", "num_key_value_heads"):
        assert getattr(config, key) == shape[key]
    assert config.vocab_size == len(tokenizer) != shape["vocab_size"]  # the trained vocabulary, not the target
    assert (config.eos_token_id, config.pad_token_id) == (tokenizer.eos_token_id, tokenizer.pad_token_id)
    assert config.tie_word_embeddings and config.bos_token_id is None and config.model_type == "qwen2"


def test_every_size_divides_its_width_among_its_heads():
    for name, size in MODEL_SIZES.items():
        assert size.hidden_size % size.num_attention_heads == 0, name
        assert size.num_attention_heads % size.num_key_value_heads == 0, name
