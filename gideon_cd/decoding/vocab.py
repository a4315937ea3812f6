"""The vocabulary as text: each token's decoded string, and a prefix index over them.

Every constraint works on characters, never on a tokenizer's internal spelling
(``Ġ`` for byte-level BPE, ``▁`` for SentencePiece, ``<0x0A>`` byte fallback).
A token's text is what it adds to a decoded sequence: decoding ``[ref, token]``
and removing the text of ``[ref]`` gives it for every decoder, including those
that drop a leading space at the start of a text. Special tokens, and tokens
that are partial UTF-8 (their text holds U+FFFD), get no text: they can never
appear inside a plan.

The trie is held two ways, both flat (a dict-of-dicts trie of a 150,000-token
vocabulary takes hundreds of megabytes): a sorted array of the distinct token
texts, where the tokens that start with a prefix form one contiguous range found
by binary search (the grammar constraint's tokenizing and inspection use it), and
a prefix table, built on first use, that maps every prefix of every token text to
the ids spelled exactly so plus a flag for "longer tokens start here" (the trie's
nodes, one dict probe per character; the state constraint walks this). Both build
in well under a second for 150k tokens and take tens of megabytes; a walk costs
time in proportion to the characters it visits, never to the vocabulary.
"""

from __future__ import annotations

import threading
import weakref
from bisect import bisect_left
from dataclasses import dataclass, field
from typing import Any

_CACHE: weakref.WeakKeyDictionary[Any, VocabIndex] = weakref.WeakKeyDictionary()
_LOCK = threading.Lock()


def _special_ids(tokenizer, added: dict) -> set[int]:
    ids = set(getattr(tokenizer, "all_special_ids", ()) or ())
    ids.update(i for i, tok in added.items() if getattr(tok, "special", False))
    return ids


def token_texts(tokenizer, fast: bool = True) -> list[str | None]:
    """The text each token id adds to a decoded sequence; ``None`` for special and partial-UTF-8 tokens.

    Byte-level BPE decoders (GPT-2, Qwen2) are mapped directly from the token spelling
    (``fast``, several times quicker on a 150k vocabulary); every other decoder goes through
    the decode-after-a-reference method, which the fast path agrees with.
    """
    size = max(len(tokenizer), getattr(tokenizer, "vocab_size", 0) or 0)
    added = getattr(tokenizer, "added_tokens_decoder", {}) or {}  # built on each access: costly, read once
    special = _special_ids(tokenizer, added)
    backend = getattr(tokenizer, "backend_tokenizer", None)
    if fast and backend is not None:
        from tokenizers import decoders

        if isinstance(backend.decoder, decoders.ByteLevel):
            return _byte_level_texts(backend, added, special, size)
    ref = _reference_id(tokenizer, special, size)
    if backend is not None:
        base = backend.decode([ref], skip_special_tokens=False)
        decoded = backend.decode_batch([[ref, i] for i in range(size)], skip_special_tokens=False)
    else:  # a slow (pure Python) tokenizer: same idea, one call per token
        base = tokenizer.decode([ref], skip_special_tokens=False, clean_up_tokenization_spaces=False)
        decoded = [
            tokenizer.decode([ref, i], skip_special_tokens=False, clean_up_tokenization_spaces=False)
            for i in range(size)
        ]
    texts: list[str | None] = []
    cut = len(base)
    for i, text in enumerate(decoded):
        if i in special or not text.startswith(base):
            texts.append(None)
            continue
        piece = text[cut:]
        texts.append(piece if piece and "\ufffd" not in piece else None)
    return texts


def _byte_level_texts(backend, added: dict, special: set[int], size: int) -> list[str | None]:
    """Token texts of a byte-level BPE: undo the byte-to-unicode mapping, decode UTF-8.

    As in the ``tokenizers`` ByteLevel decoder, a character outside the mapping (in an
    added token such as ``)\\n(``) stands for its own UTF-8 bytes; added tokens pass
    through the same mapping, so the texts are exactly what ``decode`` produces.
    """
    table = {c: bytes((b,)) for c, b in _unicode_to_byte().items()}

    def text_of(spelling: str) -> str | None:
        try:
            return b"".join(table.get(c) or c.encode() for c in spelling).decode("utf-8") or None
        except UnicodeDecodeError:  # partial UTF-8
            return None

    texts: list[str | None] = [None] * size
    for token, i in backend.get_vocab(with_added_tokens=False).items():
        if i < size and i not in special:
            texts[i] = text_of(token)
    for i, token in added.items():
        if i < size and i not in special:
            texts[i] = text_of(token.content)
    return texts


def _unicode_to_byte() -> dict[str, int]:
    """The inverse of GPT-2's byte-to-unicode table (printable bytes map to themselves)."""
    keep = (
        list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1)) + list(range(ord("®"), ord("ÿ") + 1))
    )
    table, extra = {}, 0
    for b in range(256):
        if b in keep:
            table[chr(b)] = b
        else:
            table[chr(256 + extra)] = b
            extra += 1
    return table


def _reference_id(tokenizer, special: set[int], size: int) -> int:
    """An ordinary token whose text is stable, to decode every other token after."""
    for candidate in ("a", "x", "0", "e"):
        ids = tokenizer.convert_tokens_to_ids([candidate])
        if ids and ids[0] is not None and ids[0] not in special and ids[0] != getattr(tokenizer, "unk_token_id", None):
            return int(ids[0])
    return next(i for i in range(size) if i not in special)


@dataclass
class VocabIndex:
    """Distinct token texts in sorted order, the ids of each, and each id's text."""

    strings: list[str]
    ids: list[tuple[int, ...]]
    texts: list[str | None]
    vocab_size: int
    max_len: int = 0
    _full: tuple[int, int] = field(default=(0, 0), repr=False)
    _prefixes: dict[str, tuple[int, ...]] | None = field(default=None, repr=False)

    @classmethod
    def build(cls, tokenizer) -> VocabIndex:
        texts = token_texts(tokenizer)
        by_text: dict[str, list[int]] = {}
        for i, text in enumerate(texts):
            if text is not None:
                by_text.setdefault(text, []).append(i)
        strings = sorted(by_text)
        index = cls(strings, [tuple(by_text[s]) for s in strings], texts, len(texts))
        index.max_len = max((len(s) for s in strings), default=0)
        index._full = (0, len(strings))
        return index

    @property
    def prefixes(self) -> dict[str, tuple[int, ...]]:
        """The flat prefix table (see :func:`_prefix_table`), built on first use (the grammar constraint needs none)."""
        if self._prefixes is None:
            self._prefixes = _prefix_table(self.strings, self.ids)
        return self._prefixes

    @property
    def root(self) -> tuple[int, int]:
        """The range of every token (the trie's root)."""
        return self._full

    def child(self, lo: int, hi: int, prefix: str) -> tuple[int, int]:
        """The range of tokens starting with ``prefix`` inside ``[lo, hi)`` (which holds ``prefix[:-1]``'s)."""
        strings = self.strings
        start = bisect_left(strings, prefix, lo, hi)
        if start == hi or not strings[start].startswith(prefix):
            return start, start
        end = bisect_left(strings, prefix[:-1] + chr(ord(prefix[-1]) + 1), start, hi)
        return start, end

    def exact(self, lo: int, hi: int, prefix: str) -> tuple[int, ...]:
        """Ids of the tokens whose text is exactly ``prefix`` (its range starts with it when present)."""
        if lo < hi and self.strings[lo] == prefix:
            return self.ids[lo]
        return ()


LONGER = -1  # last element of a prefix-table entry when longer tokens start with the prefix
_ONLY_LONGER = (LONGER,)


def _prefix_table(strings: list[str], ids: list[tuple[int, ...]]) -> dict[str, tuple[int, ...]]:
    """Every prefix of every token text -> the ids spelled exactly so, then ``LONGER`` if longer ones exist.

    The walk of the state constraint looks each character up here in O(1) (a dict probe
    instead of two binary searches): it is the trie's edge set, flattened. Strings in
    sorted order mean a prefix's own entry is always written before its extensions.
    """
    table: dict[str, tuple[int, ...]] = {}
    for text, exact in zip(strings, ids):
        for k in range(1, len(text)):
            head = text[:k]
            entry = table.get(head)
            if entry is None:
                table[head] = _ONLY_LONGER
            elif entry[-1] != LONGER:
                table[head] = entry + _ONLY_LONGER
        table[text] = exact  # never seen before: its extensions sort after it
    return table


def vocab_index(tokenizer) -> VocabIndex:
    """The (cached) :class:`VocabIndex` of ``tokenizer``; built once per tokenizer object."""
    with _LOCK:
        try:
            return _CACHE[tokenizer]
        except (KeyError, TypeError):
            pass
        index = VocabIndex.build(tokenizer)
        try:
            _CACHE[tokenizer] = index
        except TypeError:  # not weak-referenceable: no caching, still correct
            pass
        return index
