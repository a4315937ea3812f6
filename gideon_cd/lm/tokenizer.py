"""A byte-level BPE tokenizer trained on a planning dataset, for models trained from scratch.

The pipeline is exactly Qwen2's (NFC, Qwen2's pre-tokenization regex, byte-level
mapping without a second regex, byte-level decoding). That is not only a style
choice: ``AutoTokenizer`` loads a tokenizer saved beside a ``qwen2`` config as
``Qwen2Tokenizer``, which rebuilds that pipeline around the saved vocabulary and
merges, so any other pre-tokenizer would silently tokenize differently at
planning time than in training. Within it PDDL names still come out well: BPE
learns ``(move``, ``-link``, `` angle`` and the like as single tokens, and the
names of the dataset's objects, actions and predicates are added as whole tokens
(added tokens are matched before pre-tokenization and survive the reload).

:func:`train_tokenizer` returns a ``PreTrainedTokenizerFast`` with EOS and PAD
tokens; :func:`reload_tokenizer` saves it and loads it back the way planning will.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

EOS_TOKEN = "<|endoftext|>"
PAD_TOKEN = "<|pad|>"

# Qwen2's pre-tokenization (transformers' Qwen2Tokenizer uses the same pattern).
PRETOKENIZE_PATTERN = (
    r"(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}| ?[^\s\p{L}\p{N}]+[\r\n]*|\s*[\r\n]+|\s+(?!\S)|\s+"
)


def train_tokenizer(texts: Iterable[str], vocab_size: int = 2000, min_frequency: int = 2, names: Iterable[str] = ()):
    """Train a byte-level BPE on ``texts`` and wrap it as a ``PreTrainedTokenizerFast``.

    ``names`` (PDDL object, action and predicate names) become whole added tokens,
    bare, after a space and after ``(``; a name that ends in digits gives only its
    stem (``floor24`` gives ``floor``), and its digits stay single tokens, as Qwen2's
    regex splits them: ``floor24`` is `` floor`` ``2`` ``4`` whether or not any
    training problem had 24 floors. (Whole-name tokens made the names of problems
    larger than training's come out wrong: ``floor24`` as ``floor2`` and ``4``.)
    """
    from tokenizers import AddedToken, Regex, Tokenizer, decoders, models, normalizers, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE(unk_token=None, byte_fallback=False))
    tok.normalizer = normalizers.NFC()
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
    whole = sorted({stem for n in names if (stem := n.rstrip("0123456789"))})
    tok.add_tokens(
        [AddedToken(prefix + n, normalized=False, single_word=not prefix) for n in whole for prefix in ("", " ", "(")]
    )
    return PreTrainedTokenizerFast(
        tokenizer_object=tok,
        eos_token=EOS_TOKEN,
        pad_token=PAD_TOKEN,
        clean_up_tokenization_spaces=False,
    )


def reload_tokenizer(tokenizer, config, folder: Path):
    """Save ``tokenizer`` with the model ``config`` into ``folder`` and load it back with ``AutoTokenizer``.

    Training uses the reloaded object, so the token ids it learns are exactly the
    ones ``AutoTokenizer.from_pretrained(model_dir)`` produces when planning.
    """
    from transformers import AutoTokenizer

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tokenizer.save_pretrained(folder)
    config.save_pretrained(folder)
    return AutoTokenizer.from_pretrained(folder)
