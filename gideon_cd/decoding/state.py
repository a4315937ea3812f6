"""The state constraint: a ``transformers`` logits processor that only lets executable plans through.

For every row the processor keeps a cursor into the :class:`PlanTree` (the
node of the completed actions and the position inside the current action's
continuation trie). A row's cursor is found from the previous step's row with
the same tokens (the same row index for greedy search and sampling, any row for
beam search, which reorders them), so one step costs one token's characters;
a row with no known parent is replayed from its text. The allowed tokens are
found by walking the vocabulary's trie (compiled, or its flat prefix table) and
the continuation trie together, and cached per trie position (rows and beams
that share a prefix share the work): a token is allowed when its whole text is a path in the trie, crossing the end of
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
``prompt_length`` for generation loops that add several tokens per step). A given
``prompt_length`` must be the prompt length of every ``generate`` call the
processor serves: then a single row is followed by its length alone, without
comparing its tokens.
A finished row (EOS or PAD) is left alone; a row holding a token the constraint
never allowed (a forced first token, say) can only end.

Masking costs O(allowed tokens) a row, not O(vocabulary): on CPU the processor
returns its own all ``-inf`` buffer with the allowed scores copied in, and next
time puts ``-inf`` back at just those positions (writing ``-inf`` over a
150,000-entry row costs more than the rest of a step). The returned tensor is
therefore not ``scores``; a buffer is reused only once the tensor handed out from
it has been dropped, so scores that ``generate`` keeps (``output_scores``) are
never overwritten. GPU scores are always masked in place with torch ops.

The per-token work (reading the sampled token, walking the prefix table, writing
the buffer) runs in a small compiled module when one could be built
(:mod:`gideon_cd.decoding.native`; ``use_native=False`` or ``GIDEON_CD_NATIVE=0``
turn it off): inside ``generate`` every call starts with the caches cold from the
forward pass, where each numpy or torch call costs microseconds. Without it the
same steps run in Python and numpy, and below 32,768 tokens (where an O(vocab)
fill is then cheaper than the bookkeeping) and with ``reuse_buffer=False``
``scores`` is masked in place through a numpy view.
"""

from __future__ import annotations

import sys
from array import array as typed_array
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from transformers import LogitsProcessor

from gideon_cd.decoding.native import native
from gideon_cd.decoding.plan_tree import ActionEnd, PlanNode, PlanTree, Trie
from gideon_cd.decoding.vocab import LONGER, VocabIndex, vocab_index
from gideon_cd.errors import ModelError
from gideon_cd.pddl.simulator import Simulator, State

_ID_SET_CACHE = 50_000  # distinct allowed-id sets kept per vocabulary (a few MB)
_BYTE_ORDER = sys.byteorder  # of the int64 token ids read as raw bytes
# From this many tokens a row, writing -inf over it costs more than keeping a buffer (measured
# on CPU inside generate: an O(vocab) fill is ~0.3 ns a token, the buffer ~10 us a step)
_BUFFER_MIN_VOCAB = 32_768
_NUMPY_DTYPES = (torch.float32, torch.float64, torch.float16)


def _readable_by_address(ids: torch.Tensor) -> bool:
    """Token ids the compiled module may read by raw address: CPU int64 with contiguous rows."""
    return ids.is_cpu and ids.dtype is torch.int64 and ids.is_contiguous()


class _MaskBuffer:
    """An all ``-inf`` scores buffer, its rows, and the positions each row set last time."""

    __slots__ = ("tensor", "shape", "dtype", "rows", "dirty", "address", "own_refs")

    def __init__(self, shape: tuple[int, int], dtype: torch.dtype) -> None:
        self.tensor = torch.full(shape, float("-inf"), dtype=dtype)
        self.shape, self.dtype = tuple(shape), dtype  # plain Python: comparing costs no torch call
        array = self.tensor.numpy()
        self.rows = list(array)  # 1-D row views: 1-D fancy indexing is the cheapest numpy path
        self.dirty: list[AllowedIds | None] = [_NOTHING] * shape[0]
        self.address = self.tensor.data_ptr()
        self.own_refs = sys.getrefcount(self.tensor)  # this object and the arrays over it

    def reusable(self, shape: tuple[int, int], dtype: torch.dtype) -> bool:
        """Same shape and dtype, and nobody else holds the tensor handed out last time.

        Safe by construction: a reference anywhere (a tuple of ``output_scores``, a user's
        variable) raises the count, and then a fresh buffer is taken.
        """
        if self.shape != shape or self.dtype is not dtype:
            return False
        return sys.getrefcount(self.tensor) <= self.own_refs


class AllowedIds:
    """One allowed-id set: its raw native-order int64 bytes and, made on first use, a numpy array.

    The compiled path reads and writes only the bytes; the array is built lazily because a
    numpy call in a cold ``generate`` step costs several microseconds.
    """

    __slots__ = ("raw", "_array")

    def __init__(self, raw: bytes) -> None:
        self.raw = raw
        self._array: np.ndarray | None = None

    @classmethod
    def of(cls, ids: Sequence[int]) -> AllowedIds:
        return cls(typed_array("q", ids).tobytes())

    @property
    def array(self) -> np.ndarray:
        if self._array is None:
            self._array = np.frombuffer(self.raw, dtype=np.int64).copy()
        return self._array

    def __len__(self) -> int:
        return len(self.raw) // 8


_NOTHING = AllowedIds(b"")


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
    """Mask every token that would make the plan text stop being a prefix of an executable plan.

    ``use_native``: ``None`` (default) runs the compiled inner loops when they could be
    built, ``False`` always the pure-Python path, ``True`` requires the compiled one
    (a :class:`ModelError` where it cannot be built). Both give the same masks.
    """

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
        reuse_buffer: bool | None = None,
        use_native: bool | None = None,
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
        self.reuse_buffer = reuse_buffer
        self._eos_only = AllowedIds.of((self.eos_id,))
        self._native = None if use_native is False else native()
        if use_native and self._native is None:
            raise ModelError("the compiled constraint (gideon_cd/decoding/_native.c) could not be built here")
        self._device_ids: dict[tuple[int, torch.device], tuple[np.ndarray, torch.Tensor]] = {}
        self._buffers: list[_MaskBuffer | None] = [None, None]
        self._turn = 0
        self.reset()

    def reset(self) -> None:
        """Forget the rows of the previous ``generate`` call."""
        self._start: int | None = None
        self._last_len = -1
        self._prev_rows: list[bytes] = []  # the previous step's rows as raw token bytes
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
        dtype = scores.dtype
        if not (scores.is_cpu and dtype in _NUMPY_DTYPES and not scores.requires_grad):
            return self._mask_with_torch(self._track(input_ids), scores)
        shape = scores.shape
        compiled = self._native is not None and dtype is torch.float32 and scores.is_contiguous()
        if not (self.reuse_buffer or (self.reuse_buffer is None and (compiled or shape[1] >= _BUFFER_MIN_VOCAB))):
            return self._mask_in_place(self._track(input_ids), scores)
        buffer = self._take_buffer(shape, dtype)
        if not compiled:
            return self._mask_into_buffer(self._track(input_ids), scores, buffer)
        if self._compiled_step(input_ids, scores, buffer):
            return buffer.tensor
        return self._mask_into_buffer_native(self._track(input_ids), scores, shape[1], buffer)

    def _track(self, input_ids: torch.Tensor) -> list[Cursor]:
        """Follow every row to this step (see :meth:`_cursors`) and keep the cursors for the next."""
        cursors = self._prev = self._cursors(input_ids)
        return cursors

    def _compiled_step(self, input_ids: torch.Tensor, scores: torch.Tensor, buffer: _MaskBuffer) -> bool:
        """The common step of one row inside an action, in one C call; False when Python must take it.

        The conditions are those of the batch-1 fast path of :meth:`_cursors`, plus ids
        whose address is safe to read and a row still inside the plan.
        """
        if not (self._one_row_on(input_ids.shape[0]) and _readable_by_address(input_ids)):
            return False
        cursor = self._prev[0]
        if cursor.ended or cursor.violated:
            return False
        previous = buffer.dirty[0]
        done = self._native.step(
            input_ids.data_ptr(),
            self._last_len - 1,
            self.vocab.texts,
            cursor.pos,
            cursor.node.masks,
            AllowedIds,
            self.vocab.compiled_trie(),
            scores.data_ptr(),
            buffer.address,
            buffer.shape[1],
            None if previous is None else previous.raw,
        )
        if done is None:
            return False
        pos, allowed = done
        self._prev = [Cursor(cursor.node, pos)]
        self._prev_rows = []
        buffer.dirty[0] = allowed
        return True

    def _take_buffer(self, shape: tuple[int, int], dtype: torch.dtype) -> _MaskBuffer:
        """This step's all ``-inf`` buffer (except where it was written last time).

        Each buffer remembers which positions it set last time, and the masking puts
        ``-inf`` back there only. Two buffers alternate (``generate`` still holds the last
        one while it asks for the next), and a buffer is reused only when nobody else holds
        it; when something kept it (``output_scores=True``), a fresh buffer is taken, so
        returned scores are never overwritten.
        """
        turn = self._turn = 1 - self._turn
        buffer = self._buffers[turn]
        if buffer is None or not buffer.reusable(shape, dtype):
            buffer = self._buffers[turn] = _MaskBuffer(shape, dtype)
        return buffer

    def _mask_into_buffer(self, cursors: list[Cursor], scores: torch.Tensor, buffer: _MaskBuffer) -> torch.Tensor:
        """Write the allowed scores into ``buffer`` through numpy views: O(allowed) a row, nothing O(vocab)."""
        source, rows, dirty = scores.numpy(), buffer.rows, buffer.dirty
        allowed_of = self._allowed_ids
        for r, cursor in enumerate(cursors):
            target, previous = rows[r], dirty[r]
            if cursor.ended:  # generate pads finished rows itself; hand their scores on untouched
                target[:] = source[r]
                dirty[r] = None
                continue
            allowed = allowed_of(cursor)
            if previous is None:
                target.fill(-np.inf)
            elif previous is not allowed and len(previous):  # the same set is overwritten anyway
                target[previous.array] = -np.inf
            target[allowed.array] = source[r][allowed.array]
            dirty[r] = allowed
        return buffer.tensor

    def _mask_into_buffer_native(
        self, cursors: list[Cursor], scores: torch.Tensor, width: int, buffer: _MaskBuffer
    ) -> torch.Tensor:
        """The same as :meth:`_mask_into_buffer` in C, from raw addresses (float32, contiguous rows)."""
        mask_row, dirty = self._native.mask_row, buffer.dirty
        source, target, row_bytes = scores.data_ptr(), buffer.address, 4 * width
        allowed_of = self._allowed_ids
        for r, cursor in enumerate(cursors):
            if cursor.ended:
                buffer.rows[r][:] = scores.numpy()[r]
                dirty[r] = None
                continue
            allowed, previous = allowed_of(cursor), dirty[r]
            offset = r * row_bytes
            mask_row(source + offset, target + offset, width, allowed.raw, None if previous is None else previous.raw)
            dirty[r] = allowed
        return buffer.tensor

    def _mask_in_place(self, cursors: list[Cursor], scores: torch.Tensor) -> torch.Tensor:
        """Mask ``scores`` itself through a numpy view (an O(vocab) fill a row)."""
        array = scores.numpy()
        allowed_of = self._allowed_ids
        for r, cursor in enumerate(cursors):
            if cursor.ended:
                continue
            allowed = allowed_of(cursor).array
            row = array[r]  # 1-D fancy indexing: far cheaper than array[r, allowed] in a cold step
            kept = row[allowed]
            row.fill(-np.inf)
            row[allowed] = kept
        return scores

    def _mask_with_torch(self, cursors: list[Cursor], scores: torch.Tensor) -> torch.Tensor:
        """Mask ``scores`` in place with torch ops (GPU scores, or dtypes numpy lacks)."""
        inf = float("-inf")
        for r, cursor in enumerate(cursors):
            if cursor.ended:
                continue
            allowed = self._allowed_tensor(cursor, scores.device)
            row = scores[r]
            kept = row.index_select(0, allowed)
            row.fill_(inf)  # in place: scores is this step's fresh tensor
            row.index_copy_(0, allowed, kept)
        return scores

    def _tree_index(self, row: int, batch: int) -> int:
        per = max(1, batch // len(self.trees))
        return min(row // per, len(self.trees) - 1)

    def _tree_of(self, row: int, batch: int) -> PlanTree:
        return self.trees[self._tree_index(row, batch)]

    def _cursors(self, input_ids: torch.Tensor) -> list[Cursor]:
        """Each row's cursor: its parent row of the previous step advanced by one token, else a replay.

        Rows are compared as raw token bytes (one C-level compare or dict probe a row):
        inside ``generate`` every call runs with caches cold from the forward pass, where
        a few bytes operations cost far less than array comparisons.
        """
        batch = input_ids.shape[0]
        prev, prev_rows = self._prev, self._prev_rows
        if self._one_row_on(batch):
            self._prev_rows = []
            lib = self._native
            if lib is not None and _readable_by_address(input_ids):
                last = lib.read_int64(input_ids.data_ptr(), self._last_len - 1)
            else:
                last = int(input_ids.numpy()[0, -1] if input_ids.is_cpu else input_ids[0, -1])
            return [self._advance(prev[0], last)]
        if not input_ids.is_cpu or input_ids.dtype != torch.int64:
            input_ids = input_ids.to("cpu", torch.int64)
        data = input_ids.numpy().tobytes()
        if batch == 1:
            rows = [data]
            if len(prev_rows) == 1 and data.startswith(prev_rows[0]):  # one row, one token on: the common case
                self._prev_rows = rows
                return [self._advance(prev[0], int.from_bytes(data[-8:], _BYTE_ORDER, signed=True))]
        else:
            width = len(data) // batch
            rows = [data[r * width : (r + 1) * width] for r in range(batch)]
        self._prev_rows = rows
        same_shape = len(prev_rows) == batch
        parents = None
        cursors = []
        for r, row in enumerate(rows):
            head = row[:-8]
            if same_shape and prev_rows[r] == head:  # greedy search and sampling keep the row order
                parent = r
            else:  # beams reorder rows: any previous row of the same problem
                if parents is None:
                    parents = {(self._tree_index(q, batch), b): q for q, b in reversed(list(enumerate(prev_rows)))}
                parent = parents.get((self._tree_index(r, batch), head))
            if parent is not None:
                cursors.append(self._advance(prev[parent], int.from_bytes(row[-8:], _BYTE_ORDER, signed=True)))
                continue
            tree = self._tree_of(r, batch)
            cursor = Cursor(tree.root, tree.root.trie)
            for token in input_ids[r, self._start :].tolist():
                cursor = self._advance(cursor, token)
            cursors.append(cursor)
        return cursors

    def _one_row_on(self, batch: int) -> bool:
        """One row, one token on, and a known prompt length: the row's cursor follows by one token.

        Every new generation starts at the prompt length, never at the previous length
        plus one (see :meth:`__call__`), so nothing needs comparing.
        """
        return batch == 1 and len(self._prev) == 1 and self.prompt_length is not None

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

    def _allowed_ids(self, cursor: Cursor) -> AllowedIds:
        """Token ids allowed after ``cursor`` (cached per trie position; identical sets share one array)."""
        if cursor.violated:
            return self._eos_only
        node, pos = cursor.node, cursor.pos
        key = id(pos)
        cached = node.masks.get(key)
        if cached is not None:
            return cached
        may_end = False
        if pos is node.trie:
            if node.must_end:
                node.masks[key] = self._eos_only
                return self._eos_only
            may_end = node.may_end
        if self._native is not None:
            raw = bytearray(self._eos_only.raw if may_end else b"")
            self._walk_compiled(node, pos, 0, raw)
            result = AllowedIds(bytes(raw)) if raw else self._eos_only
        else:
            found = [self.eos_id] if may_end else []
            self._walk(node, pos, "", found)
            result = self._id_set(tuple(found) or (self.eos_id,))
        node.masks[key] = result
        return result

    def _id_set(self, ids: tuple[int, ...]) -> AllowedIds:
        """The :class:`AllowedIds` of ``ids``, shared by every position that allows the same set.

        Allowed sets are small and repeat (inside an object name, one token), and building
        an array costs far more than a dict probe: the cache lives on the vocabulary index,
        so every processor of one tokenizer shares it (bounded: cleared when it grows large).
        """
        cache = self.vocab.id_sets
        found = cache.get(ids)
        if found is None:
            if len(cache) >= _ID_SET_CACHE:
                cache.clear()
            found = cache[ids] = AllowedIds.of(ids)
        return found

    def _allowed_tensor(self, cursor: Cursor, device: torch.device) -> torch.Tensor:
        """The allowed ids as a tensor on ``device`` (one copy per array and device)."""
        array = self._allowed_ids(cursor).array
        key = (id(array), device)
        entry = self._device_ids.get(key)
        if entry is None or entry[0] is not array:
            entry = self._device_ids[key] = (array, torch.from_numpy(array).to(device))
        return entry[1]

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

    def _walk_compiled(self, node: PlanNode, pos: Trie, vnode: int, found: bytearray) -> None:
        """:meth:`_walk` in C over the compiled vocabulary trie, from its node ``vnode``; ids as raw bytes.

        The C walk stops where tokens run past an action's end and hands those back; they
        go on here in the successor's trie (expanding it is the simulator's work).
        """
        for vchild, end in self._native.walk_vocab(self.vocab.compiled_trie(), pos, vnode, found):
            child = node.child(end.action)
            self._walk_compiled(child, child.trie, vchild, found)
