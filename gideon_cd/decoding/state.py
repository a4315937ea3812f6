"""The state constraint: a ``transformers`` logits processor that only lets executable plans through.

For every row the processor keeps a cursor into the :class:`PlanTree` (the
node of the completed actions and the position inside the current action's
continuation trie). A row's cursor is found from the previous step's row with
the same tokens (the same row index for greedy search and sampling, any row for
beam search, which reorders them), so one step costs one token's characters;
a row with no known parent is replayed from its text. The allowed tokens are
found by walking the vocabulary's prefix table and the continuation trie
together, and cached per trie position (rows and beams that share a prefix
share the work): a
token is allowed when its whole text is a path in the trie, crossing the end of
an action into the successor node's trie when a token such as ``)\\n(`` does.
End-of-sequence is allowed only when the goal holds (then it is the only choice
with ``stop_at_goal``), and forced at a dead end or at the step limit.

Use: ``model.generate(**inputs, logits_processor=[StateConstraintProcessor(tokenizer, sim)])``
with any search, batch size and left padding (all rows' generated text starts
at the padded prompt length). Every row decodes the same problem unless a list
of simulators (one per prompt, in prompt order; ``generate`` expands each prompt
into a run of consecutive rows for beams and return sequences) is given. The prompt
length is taken from the first call unless ``prompt_length`` is passed; a call
whose length is not the previous one plus one starts a new generation (pass
``prompt_length`` for generation loops that add several tokens per step).
A finished row (EOS or PAD) is left alone; a row holding a token the constraint
never allowed (a forced first token, say) can only end.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from transformers import LogitsProcessor

from ..errors import ModelError
from ..simulator import Simulator, State
from .plan_tree import ActionEnd, PlanNode, PlanTree, Trie
from .vocab import LONGER, VocabIndex, vocab_index

_ID_TENSOR_CACHE = 50_000  # distinct allowed-id sets kept per vocabulary (a few MB)


@dataclass(slots=True)
class Cursor:
    """Where a row is: ``node`` (completed actions) and ``pos`` inside ``node.trie``; ``ended`` once it stopped."""

    node: PlanNode
    pos: Trie
    ended: bool = False
    violated: bool = False

    @property
    def at_boundary(self) -> bool:
        return self.pos is self.node.trie


def eos_id_of(tokenizer) -> int:
    eos = tokenizer.eos_token_id
    if eos is None:
        raise ModelError("the tokenizer has no end-of-sequence token; the constraint needs one to end a plan")
    return int(eos[0] if isinstance(eos, list) else eos)


class StateConstraintProcessor(LogitsProcessor):
    """Mask every token that would make the plan text stop being a prefix of an executable plan."""

    def __init__(
        self,
        tokenizer,
        simulators: Simulator | Sequence[Simulator],
        *,
        initial_states: State | Sequence[State | None] | None = None,
        prompt_length: int | None = None,
        max_steps: int = 10**9,
        stop_at_goal: bool = True,
        avoid_loops: bool = True,
        visited_states: Sequence[State] = (),
    ) -> None:
        sims = [simulators] if isinstance(simulators, Simulator) else list(simulators)
        if initial_states is None or isinstance(initial_states, State | frozenset):
            states = [initial_states] * len(sims)
        else:
            states = list(initial_states)
        self.trees = [
            PlanTree(
                s, st, max_steps=max_steps, stop_at_goal=stop_at_goal, avoid_loops=avoid_loops, visited=visited_states
            )
            for s, st in zip(sims, states)
        ]
        self.vocab: VocabIndex = vocab_index(tokenizer)
        self.eos_id = eos_id_of(tokenizer)
        self.end_ids = {self.eos_id, *(i for i in (tokenizer.pad_token_id,) if i is not None)}
        self.prompt_length = prompt_length
        self._eos_only = torch.tensor([self.eos_id])
        self._device = torch.device("cpu")
        self.reset()

    def reset(self) -> None:
        """Forget the rows of the previous ``generate`` call."""
        self._start: int | None = None
        self._last_len = -1
        self._prev_ids: torch.Tensor | None = None
        self._prev: list[Cursor] = []

    # --- public inspection -----------------------------------------------------------------------

    @property
    def cursors(self) -> list[Cursor]:
        """The rows' cursors after the last call (row order of that call)."""
        return list(self._prev)

    # --- the processor ---------------------------------------------------------------------------

    def __call__(self, input_ids: torch.LongTensor, scores: torch.FloatTensor) -> torch.FloatTensor:
        length = input_ids.shape[1]
        if self._start is None or length != self._last_len + 1:
            self.reset()
            self._start = self.prompt_length if self.prompt_length is not None else length
        self._last_len = length
        ids = input_ids[:, self._start :]
        if ids.device.type != "cpu":
            ids = ids.cpu()
        cursors = self._cursors(ids)
        self._prev_ids, self._prev = ids, cursors
        if self._device != scores.device:
            self._device = scores.device
            self._eos_only = self._eos_only.to(self._device)  # cached masks follow the scores' device
        inf = float("-inf")
        allowed_of = self.allowed
        for r, cursor in enumerate(cursors):
            if cursor.ended:  # generate pads finished rows itself
                continue
            allowed = allowed_of(cursor)
            # three in-place ops, O(allowed) + one O(vocab) fill (the floor); measured faster on CPU
            # than a cached bool row with masked_fill_ (which reads a second vocab-sized row)
            row = scores[r]
            kept = row.index_select(0, allowed)
            row.fill_(inf)  # in place: scores is this step's fresh tensor
            row.index_copy_(0, allowed, kept)
        return scores

    def _tree_of(self, row: int, batch: int) -> PlanTree:
        per = max(1, batch // len(self.trees))
        return self.trees[min(row // per, len(self.trees) - 1)]

    def _cursors(self, ids: torch.Tensor) -> list[Cursor]:
        batch, n = ids.shape
        if n == 0:
            return [Cursor(t.root, t.root.trie) for t in (self._tree_of(r, batch) for r in range(batch))]
        prev_ids, prev = self._prev_ids, self._prev
        parents = [-1] * batch
        if prev_ids is not None and prev_ids.shape[1] == n - 1 and prev:
            heads = ids[:, :-1]
            if prev_ids.shape[0] == batch:
                if torch.equal(prev_ids, heads):  # greedy search and sampling: rows keep their order
                    advance = self._advance
                    return [advance(c, t) for c, t in zip(prev, ids[:, -1].tolist())]
                same = (prev_ids == heads).all(dim=1).tolist()
                parents = [r if s else -1 for r, s in enumerate(same)]
            for r in range(batch):
                if parents[r] < 0:
                    match = (prev_ids == heads[r]).all(dim=1).nonzero()
                    if len(match):
                        parents[r] = int(match[0])
        last = ids[:, -1].tolist()
        cursors = []
        for r in range(batch):
            if parents[r] >= 0:
                cursors.append(self._advance(prev[parents[r]], last[r]))
            else:
                tree = self._tree_of(r, batch)
                cursor = Cursor(tree.root, tree.root.trie)
                for token in ids[r].tolist():
                    cursor = self._advance(cursor, token)
                cursors.append(cursor)
        return cursors

    def _advance(self, cursor: Cursor, token: int) -> Cursor:
        """The cursor after ``token``; a row ends at EOS/PAD and at any token the constraint did not allow."""
        if cursor.ended:
            return cursor
        if token in self.end_ids:
            return Cursor(cursor.node, cursor.pos, ended=True)
        text = self.vocab.texts[token] if token < len(self.vocab.texts) else None
        if text is None:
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

    def allowed(self, cursor: Cursor) -> torch.Tensor:
        """Token ids allowed after ``cursor`` (cached per trie position)."""
        if cursor.violated:
            return self._eos_only
        node, pos = cursor.node, cursor.pos
        key = id(pos)
        cached = node.masks.get(key)
        if cached is not None and cached.device == self._device:
            return cached
        found: list[int] = []
        if pos is node.trie:
            if node.must_end:
                node.masks[key] = self._eos_only
                return self._eos_only
            if node.may_end:
                found.append(self.eos_id)
        self._walk(node, pos, "", found)
        result = self._id_tensor(tuple(found) or (self.eos_id,))
        node.masks[key] = result
        return result

    def _id_tensor(self, ids: tuple[int, ...]) -> torch.Tensor:
        """The tensor of ``ids`` on the scores' device, shared by every position that allows the same set.

        Allowed sets are small and repeat (inside an object name, one token), and building a
        tensor costs far more than a dict probe: the cache lives on the vocabulary index, so
        every processor of one tokenizer shares it (bounded: cleared when it grows large).
        """
        key = (self._device, ids)
        cache = self.vocab.id_tensors
        tensor = cache.get(key)
        if tensor is None:
            if len(cache) >= _ID_TENSOR_CACHE:
                cache.clear()
            tensor = torch.from_numpy(np.fromiter(ids, dtype=np.int64, count=len(ids)))
            if self._device.type != "cpu":
                tensor = tensor.to(self._device)
            cache[key] = tensor
        return tensor

    def _walk(self, node: PlanNode, pos: Trie, prefix: str, found: list[int]) -> None:
        """Collect the tokens whose text is a path from ``pos`` (crossing into successor nodes' tries)."""
        table = self.vocab.prefixes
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
