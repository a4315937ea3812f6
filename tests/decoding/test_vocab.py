"""Token texts and the sorted-array vocabulary trie, for three tokenizer families."""

from __future__ import annotations

import gc

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gideon_cd.decoding.vocab import LONGER, VocabIndex, token_texts, vocab_index
from tests.helpers.tiny_models import FAMILIES, build_tokenizer, tiny

PLAN = "(move-link-to-central link1 joint3 joint1 gright)\n(take-links-to-move link2 link1 joint1 gleft gright)\n"
NAMES = ["move-link-to-central", "link1", "joint3", "angle315", "gleft", "release-links"]
plan_text = st.lists(st.lists(st.sampled_from(NAMES), min_size=1, max_size=5), min_size=1, max_size=4).map(
    lambda lines: "".join("(" + " ".join(words) + ")\n" for words in lines)
)


@pytest.fixture(scope="module", params=FAMILIES)
def tok(request):
    return tiny(request.param)[1]


def test_texts_concatenate_to_the_encoded_text(tok):
    # SentencePiece marks the first word of a text with a space (its decoder drops it again)
    texts = token_texts(tok)
    ids = tok(PLAN, add_special_tokens=False)["input_ids"]
    assert "".join(texts[i] for i in ids) in (PLAN, " " + PLAN)
    assert tok.decode(ids) == PLAN  # the index agrees with the tokenizer's own decoder


@settings(max_examples=40, deadline=None)
@given(text=plan_text)
def test_any_plan_text_round_trips_through_token_texts(text):
    for family in FAMILIES:
        tokenizer = tiny(family)[1]
        index = vocab_index(tokenizer)
        ids = tokenizer(text, add_special_tokens=False)["input_ids"]
        assert "".join(index.texts[i] for i in ids) in (text, " " + text)


def test_special_tokens_have_no_text(tok):
    texts = vocab_index(tok).texts
    assert texts[tok.eos_token_id] is None and texts[tok.pad_token_id] is None
    assert all(t is None for i, t in enumerate(texts) if i in tok.all_special_ids)


def test_cross_action_tokens_are_indexed(tok):
    index = vocab_index(tok)
    lo, hi = index.child(*index.child(*index.root, ")"), ")\n")
    assert index.exact(*index.child(lo, hi, ")\n("), ")\n(")


def test_byte_level_partial_utf8_tokens_are_excluded():
    tokenizer = build_tokenizer("byte_bpe")
    byte_c3 = tokenizer.convert_tokens_to_ids("Ã")  # the byte 0xC3 alone: a partial UTF-8 sequence
    assert vocab_index(tokenizer).texts[byte_c3] is None
    assert vocab_index(tokenizer).texts[tokenizer.convert_tokens_to_ids("(")] == "("


def test_sentencepiece_word_prefix_is_a_space():
    tokenizer = tiny("sentencepiece")[1]
    texts = vocab_index(tokenizer).texts
    for token, i in tokenizer.get_vocab().items():
        if token.startswith("▁") and len(token) > 1 and i not in tokenizer.all_special_ids:
            assert texts[i] == " " + token[1:].replace("▁", " ")


def test_index_is_built_once_per_tokenizer(tok):
    assert vocab_index(tok) is vocab_index(tok)


@settings(max_examples=60, deadline=None)
@given(prefix=st.text(alphabet="()- \nabcegijklmnorstv0123456789", min_size=1, max_size=6))
def test_child_ranges_match_brute_force(prefix):
    for family in FAMILIES:
        index: VocabIndex = vocab_index(tiny(family)[1])
        lo, hi = index.root
        for k in range(1, len(prefix) + 1):
            lo, hi = index.child(lo, hi, prefix[:k])
        expected = {s for s in index.strings if s.startswith(prefix)}
        assert set(index.strings[lo:hi]) == expected
        exact = index.exact(lo, hi, prefix)
        assert set(exact) == {i for i, t in enumerate(index.texts) if t == prefix}
        entry = index.prefixes.get(prefix)  # the flat prefix table agrees with the ranges
        longer = any(s != prefix for s in expected)
        if not expected:
            assert entry is None
        else:
            assert set(entry) - {LONGER} == set(exact) and (entry[-1] == LONGER) == longer


def test_byte_level_fast_path_agrees_with_generic_decoding():
    tokenizer = build_tokenizer("byte_bpe", extra_tokens=(")\n(", "(move", "été", "é"))
    fast, generic = token_texts(tokenizer), token_texts(tokenizer, fast=False)
    assert fast == generic and fast[tokenizer.convert_tokens_to_ids(")\n(")] == ")\n("
    assert fast[tokenizer.convert_tokens_to_ids("é")] is None  # already the byte 0xE9: partial UTF-8


def test_building_leaves_the_garbage_collector_running():
    """Library code has no process-wide side effects: the index builds with the collector on, as the caller left it."""
    tokenizer = build_tokenizer("byte_bpe")
    tokenizer.add_tokens([f"(piece{i})" for i in range(5000)])  # thousands of new containers while building
    collections = []

    def count(phase, info):
        if phase == "start":
            collections.append(info["generation"])

    gc.callbacks.append(count)
    try:
        index = VocabIndex.build(tokenizer)
        assert index.prefixes
    finally:
        gc.callbacks.remove(count)
    assert gc.isenabled() and collections
