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


INDEX_HEADROOM = 3  # indexed names get whole tokens up to this multiple of the largest index seen


def largest_indices(names: Iterable[str]) -> dict[str, int]:
    """For each stem of the indexed names (``ball3``) among ``names``, its largest index."""
    from gideon_cd.pddl.logic import name_index

    largest: dict[str, int] = {}
    for stem, index in map(name_index, names):
        if stem and index is not None:
            largest[stem] = max(largest.get(stem, 0), index)
    return largest


def with_index_headroom(names: Iterable[str]) -> set[str]:
    """``names``, and for each stem with indices (``ball3``) every index up to INDEX_HEADROOM x its largest."""
    whole = {n for n in names if n}
    largest = largest_indices(whole)
    whole.update(f"{stem}{i}" for stem, top in largest.items() for i in range(1, INDEX_HEADROOM * top + 1))
    return whole


def train_tokenizer(texts: Iterable[str], vocab_size: int = 2000, min_frequency: int = 2, names: Iterable[str] = ()):
    """Train a byte-level BPE on ``texts`` and wrap it as a ``PreTrainedTokenizerFast``.

    ``names`` (PDDL object, action and predicate names) become whole added tokens,
    bare, after a space and after ``(``: Qwen2's regex splits ``floor12`` into
    ``floor 1 2``, and a small model learns to match a goal's object against the
    state's far faster when the object is one token (on courier, a 0.8M model's
    loss after 300 steps: 0.40 with whole names, 0.60 with stems and digits, where
    the digits version stayed for 600 steps). A name that ends in an index also
    gives the names of its stem up to :data:`INDEX_HEADROOM` times the largest
    index seen (``floor1`` .. ``floor36`` from a largest ``floor12``), so that the
    objects of problems up to that much larger than training's are whole tokens
    too, never a shorter name and a digit (``floor2`` ``4`` for ``floor24``);
    those tokens' embeddings are untrained. Beyond that, the prefix problem returns.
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
    whole = sorted(with_index_headroom(names))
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
