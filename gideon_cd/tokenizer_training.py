"""A byte-level BPE tokenizer trained on a planning dataset, for models trained from scratch.

Pre-tokenization follows Qwen2 (a regex split, then byte-level mapping without a
second regex) with one change that matters for PDDL: a name such as
``move-link-to-central``, ``joint1`` or ``angle315`` is one pre-token (letters,
digits, ``-`` and ``_``), so BPE can learn whole action and object names as
single tokens instead of splitting at every hyphen and digit. The result is saved
as a :class:`transformers.PreTrainedTokenizerFast` with EOS and PAD tokens and
loads with ``AutoTokenizer``.
"""

from __future__ import annotations

from collections.abc import Iterable

EOS_TOKEN = "<|endoftext|>"
PAD_TOKEN = "<|pad|>"

# PDDL names first (an optional leading space or parenthesis, a letter, then name
# characters), then
# Qwen2's own alternatives for everything else (digits one at a time, punctuation runs,
# newlines, spaces).
PRETOKENIZE_PATTERN = (
    r"[ (]?[A-Za-z_?][A-Za-z0-9_\-]*"
    r"|(?i:'s|'t|'re|'ve|'m|'ll|'d)"
    r"|[^\r\n\p{L}\p{N}]?\p{L}+"
    r"|\p{N}"
    r"| ?[^\s\p{L}\p{N}]+[\r\n]*"
    r"|\s*[\r\n]+"
    r"|\s+(?!\S)"
    r"|\s+"
)


def train_tokenizer(texts: Iterable[str], vocab_size: int = 2000, min_frequency: int = 2):
    """Train a byte-level BPE on ``texts`` and wrap it as a ``PreTrainedTokenizerFast``."""
    from tokenizers import Regex, Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE(unk_token=None, byte_fallback=False))
    tok.pre_tokenizer = pre_tokenizers.Sequence(
        [
            pre_tokenizers.Split(Regex(PRETOKENIZE_PATTERN), behavior="isolated", invert=False),
            pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False),
        ]
    )
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        min_frequency=min_frequency,
        special_tokens=[EOS_TOKEN, PAD_TOKEN],
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator(texts, trainer=trainer)
    return PreTrainedTokenizerFast(
        tokenizer_object=tok,
        eos_token=EOS_TOKEN,
        pad_token=PAD_TOKEN,
        clean_up_tokenization_spaces=False,
    )
