"""Which token ids may come next under the state constraint, apart from any tensor or model library.

A :class:`Cursor` is where a row is in the :class:`~gideon_cd.decoding.plan_tree.PlanTree`
(the node of the completed actions and the position inside the current action's
continuation trie); a token moves it along the token's characters, and
:class:`TokenConstraint` finds the allowed ids by walking the vocabulary's prefix table
and the continuation trie together, cached per trie position (rows and beams that share
a prefix share the work). A token is allowed when its whole text is a path in the trie,
crossing the end of an action into the successor node's trie when a token such as
``)\\n(`` does. End-of-sequence is allowed only when the goal holds (then it is the only
choice with ``stop_at_goal``), and forced at a dead end or at the step limit.

Nothing here imports torch: :mod:`gideon_cd.decoding.state` applies the allowed ids to
``transformers`` scores, :mod:`gideon_cd.lm.lite` to numpy logits.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gideon_cd.decoding.plan_tree import ActionEnd, PlanNode, PlanTree, Trie
from gideon_cd.decoding.vocab import LONGER, VocabIndex, vocab_index
from gideon_cd.errors import ModelError


@dataclass(slots=True, eq=False)
class Cursor:
    """Where a row is: ``node`` (completed actions) and ``pos`` inside ``node.trie``; a value, never changed.

    ``ended``: the row emitted EOS or PAD; ``violated``: it holds a token the constraint
    never allowed (a forced first token, say). Either way only EOS may follow. (Not
    frozen: a frozen dataclass costs a microsecond more to build, once a token.)
    """

    node: PlanNode
    pos: Trie
    ended: bool = False
    violated: bool = False


def eos_id_of(tokenizer) -> int:
    eos = tokenizer.eos_token_id
    if eos is None:
        raise ModelError("the tokenizer has no end-of-sequence token; the constraint needs one to end a plan")
    return int(eos[0] if isinstance(eos, list) else eos)


# --- which token ids may come next ---------------------------------------------------------------


class TokenConstraint:
    """The state constraint over one vocabulary, apart from any tensor: cursors and allowed ids."""

    def __init__(self, tokenizer) -> None:
        self.vocab: VocabIndex = vocab_index(tokenizer)
        self.table = self.vocab.prefixes  # built here, not inside the first generate step
        self.eos_id = eos_id_of(tokenizer)
        self.end_ids = frozenset({self.eos_id, *(i for i in (tokenizer.pad_token_id,) if i is not None)})
        self.eos_only = _frozen([self.eos_id])

    @staticmethod
    def start(tree: PlanTree) -> Cursor:
        """The cursor of an empty plan."""
        return Cursor(tree.root, tree.root.trie)

    def advance(self, cursor: Cursor, token: int) -> Cursor:
        """The cursor after ``token``: ended at EOS/PAD, violated at any token the constraint did not allow."""
        if cursor.ended:
            return cursor
        if token in self.end_ids:
            return Cursor(cursor.node, cursor.pos, ended=True)
        texts = self.vocab.texts
        text = texts[token] if 0 <= token < len(texts) else None
        if cursor.violated or text is None:
            return Cursor(cursor.node, cursor.pos, violated=True)
        node, pos = cursor.node, cursor.pos
        for ch in text:
            nxt = pos.get(ch)
            if nxt is None:
                return Cursor(node, pos, violated=True)
            if isinstance(nxt, ActionEnd):
                node = node.child(nxt.action)
                pos = node.trie
            else:
                pos = nxt
        return Cursor(node, pos)

    def replay(self, tree: PlanTree, tokens: Sequence[int]) -> Cursor:
        """The cursor after ``tokens`` from the empty plan."""
        cursor = self.start(tree)
        for token in tokens:
            cursor = self.advance(cursor, token)
        return cursor

    def allowed(self, cursor: Cursor) -> np.ndarray:
        """The token ids allowed after ``cursor`` (int64; cached per trie position of its node)."""
        if cursor.ended or cursor.violated:
            return self.eos_only
        node, pos = cursor.node, cursor.pos
        key = id(pos)  # the trie's dicts live as long as the node: their ids are stable
        found = node.masks.get(key)
        if found is None:
            found = node.masks[key] = self._allowed_at(node, pos)
        return found

    def _allowed_at(self, node: PlanNode, pos: Trie) -> np.ndarray:
        ids: list[int] = []
        if pos is node.trie:
            if node.must_end:
                return self.eos_only
            if node.may_end:
                ids.append(self.eos_id)
        self._walk(node, pos, "", ids)
        return _frozen(ids) if ids else self.eos_only  # no token spells on: the row can only end

    def _walk(self, node: PlanNode, pos: Trie, prefix: str, found: list[int]) -> None:
        """Collect the tokens whose text is a path from ``pos`` (crossing into successor nodes' tries)."""
        table = self.table
        for ch, nxt in pos.items():
            text = prefix + ch
            entry = table.get(text)
            if entry is None:
                continue
            if entry[-1] != LONGER:
                found.extend(entry)
                continue
            found.extend(entry[:-1])
            if isinstance(nxt, ActionEnd):  # a token runs past this action's newline
                child = node.child(nxt.action)
                self._walk(child, child.trie, text, found)
            else:
                self._walk(node, nxt, text, found)


def _frozen(ids: list[int]) -> np.ndarray:
    """A read-only int64 array: allowed sets are cached and shared by every row at their position."""
    array = np.array(ids, dtype=np.int64)
    array.flags.writeable = False
    return array
