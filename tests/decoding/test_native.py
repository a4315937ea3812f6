"""The compiled inner loops: they build, agree with brute force, refuse bad input, and can be switched off."""

from __future__ import annotations

import math
from array import array

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gideon_cd.decoding import native as native_mod
from gideon_cd.decoding.plan_tree import ActionEnd
from gideon_cd.decoding.state import StateConstraintProcessor
from gideon_cd.errors import ModelError
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import load_task
from tests.helpers.tiny_models import tiny
from tests.decoding.test_state_constraint import EXAMPLE, allowed_ids

ALPHABET = "ab(c)\n é"  # plan characters, a multi-byte one, and the newline that ends an action


def test_builds_into_a_fresh_cache_and_loads(native_module, tmp_path, monkeypatch):
    monkeypatch.setenv("GIDEON_CD_CACHE", str(tmp_path))
    target = native_mod._module_path()
    assert str(target).startswith(str(tmp_path))
    native_mod.build(target)
    module = native_mod._load(target)
    assert {"read_int64", "mask_row", "build_vocab_trie", "walk_vocab"} <= set(dir(module))
    assert not [p for p in target.parent.iterdir() if p.name.startswith(".build-")]  # no half-written file left


def test_switched_off_by_environment(monkeypatch):
    monkeypatch.setenv("GIDEON_CD_NATIVE", "0")
    assert native_mod.native() is None
    _, tokenizer = tiny("char")
    sim = Simulator(load_task(EXAMPLE.parent.parent / "domain.pddl", EXAMPLE.with_suffix(".pddl")))
    with pytest.raises(ModelError, match="could not be built"):
        StateConstraintProcessor(tokenizer, sim, use_native=True)
    proc = StateConstraintProcessor(tokenizer, sim)  # the pure-Python path serves
    assert {proc.vocab.texts[i] for i in allowed_ids(proc, [])} == {"("}


def _trie_of(lines: list[str]) -> dict:
    """A continuation trie like plan_tree.build_trie's: each line's last character maps to an action end."""
    root: dict = {}
    for line in lines:
        node = root
        for ch in line[:-1]:
            node = node.setdefault(ch, {})
        node[line[-1]] = ActionEnd(line, line)  # type: ignore[arg-type]
    return root


@settings(max_examples=60, deadline=None)
@given(
    vocab=st.lists(st.text(ALPHABET, min_size=1, max_size=5), min_size=1, max_size=40, unique=True),
    lines=st.lists(st.text(ALPHABET.replace("\n", ""), min_size=0, max_size=6), min_size=1, max_size=6),
)
def test_compiled_walk_equals_brute_force(native_module, vocab, lines):
    lines = sorted({line + "\n" for line in lines})
    strings = sorted(vocab)
    ids = [(i, i + 1000) if i % 3 == 0 else (i,) for i in range(len(strings))]  # some texts spelled by two ids
    trie = native_module.build_vocab_trie(strings, ids)
    found = bytearray()
    crossings = native_module.walk_vocab(trie, _trie_of(lines), 0, found)
    got = array("q", bytes(found)).tolist()
    expected = [i for s, group in zip(strings, ids) for i in group if any(line.startswith(s) for line in lines)]
    assert sorted(got) == sorted(expected) and len(got) == len(set(got))
    runs_on = {line for line in lines if any(s.startswith(line) and s != line for s in strings)}
    assert {end.text for _, end in crossings} == runs_on
    for vnode, end in crossings:  # each crossing continues from the node of its line's text
        more = bytearray()
        native_module.walk_vocab(trie, {ch: {} for ch in ALPHABET}, vnode, more)
        longer = {s for s in strings if s.startswith(end.text) and len(s) == len(end.text) + 1}
        assert set(array("q", bytes(more)).tolist()) == {i for s, g in zip(strings, ids) if s in longer for i in g}


def test_mask_row_copies_allowed_scores_and_rejects_bad_ids(native_module):
    source = torch.arange(8, dtype=torch.float32)
    target = torch.full((8,), -math.inf)
    allowed = array("q", [1, 5]).tobytes()
    native_module.mask_row(source.data_ptr(), target.data_ptr(), 8, allowed, None)
    assert target.tolist() == [-math.inf, 1.0, -math.inf, -math.inf, -math.inf, 5.0, -math.inf, -math.inf]
    native_module.mask_row(source.data_ptr(), target.data_ptr(), 8, array("q", [2]).tobytes(), allowed)
    assert torch.isfinite(target).nonzero().flatten().tolist() == [2]  # last time's positions put back to -inf
    before = target.clone()
    for bad in ([8], [-1]):
        with pytest.raises(IndexError, match="outside a row of 8"):
            native_module.mask_row(source.data_ptr(), target.data_ptr(), 8, array("q", bad).tobytes(), None)
    assert torch.equal(target, before)  # checked before anything is written
    with pytest.raises(TypeError):
        native_module.mask_row(source.data_ptr(), target.data_ptr(), 8, [1, 5], None)


def test_read_int64(native_module):
    ids = torch.tensor([[7, -3, 123456789012]])
    assert [native_module.read_int64(ids.data_ptr(), k) for k in range(3)] == [7, -3, 123456789012]
