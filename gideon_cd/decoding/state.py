"""The state constraint: a ``transformers`` logits processor that only lets executable plans through.

Two parts, apart:

- :class:`TokenConstraint` says which token ids may come next. A :class:`Cursor` is where
  a row is in the :class:`PlanTree` (the node of the completed actions and the position
  inside the current action's continuation trie); a token moves it along the token's
  characters, and the allowed ids are found by walking the vocabulary's prefix table and
  the continuation trie together, cached per trie position (rows and beams that share a
  prefix share the work). A token is allowed when its whole text is a path in the trie,
  crossing the end of an action into the successor node's trie when a token such as
  ``)\\n(`` does. End-of-sequence is allowed only when the goal holds (then it is the only
  choice with ``stop_at_goal``), and forced at a dead end or at the step limit.
- :func:`masked_scores` applies the allowed ids: a new tensor with each row's allowed
  scores and ``-inf`` elsewhere (numpy on CPU, torch ops on other devices); the caller's
  scores are never written, so scores kept by ``generate`` (``output_scores``) stay as
  they were.

:class:`StateConstraintProcessor` joins them: each call it finds every row's cursor from
its parent, the previous step's row with the same tokens (the same row for greedy search
and sampling, any row of the same prompt for beam search, which reorders them; one row
after one row is its own parent), so one step costs one token's characters; a row with no
known parent is replayed from its text.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from transformers import LogitsProcessor

from gideon_cd.decoding.plan_tree import ActionEnd, PlanNode, PlanTree, Trie
from gideon_cd.decoding.vocab import LONGER, VocabIndex, vocab_index
from gideon_cd.errors import ModelError
from gideon_cd.pddl.simulator import Simulator, State

_NUMPY_DTYPES = frozenset({torch.float16, torch.float32, torch.float64})
_BYTE_ORDER = sys.byteorder  # of the int64 token ids read from their bytes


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

    @property
    def at_boundary(self) -> bool:
        return self.pos is self.node.trie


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


# --- applying them ---------------------------------------------------------------------------------


def masked_scores(scores: torch.Tensor, allowed: Sequence[np.ndarray]) -> torch.Tensor:
    """A new tensor: ``scores[r, allowed[r]]`` for every row ``r``, ``-inf`` everywhere else.

    ``scores`` is only read. All rows are indexed flat (``row * width + id``) in one
    operation: numpy ``take``/``put`` on CPU (inside ``generate``, where each call starts
    with the caches cold from the forward pass, they cost a fraction of torch's indexing),
    torch ops on other devices and for dtypes numpy lacks (bfloat16) or scores that
    require grad.
    """
    width = scores.shape[-1]
    flat = allowed[0] if len(allowed) == 1 else np.concatenate([ids + r * width for r, ids in enumerate(allowed)])
    out = torch.full_like(scores, float("-inf"), memory_format=torch.contiguous_format)
    if scores.is_cpu and scores.dtype in _NUMPY_DTYPES and not scores.requires_grad:
        out.numpy().put(flat, scores.numpy().take(flat))  # take reads any layout in C order
    else:
        index = torch.tensor(flat, device=scores.device)  # a copy: the cached sets are read-only
        out.view(-1).index_copy_(0, index, scores.reshape(-1).index_select(0, index))
    return out


# --- the processor -------------------------------------------------------------------------------


class StateConstraintProcessor(LogitsProcessor):
    """Mask every token that would make the plan text stop being a prefix of an executable plan.

    ``simulators``: one :class:`Simulator` decodes the same problem in every row; a
    sequence gives one per prompt, in prompt order, and then ``generate`` expands each
    prompt into ``max(num_beams, num_return_sequences)`` consecutive rows: pass the
    same ``num_beams`` and ``num_return_sequences`` here (as for ``transformers``'
    ``PrefixConstrainedLogitsProcessor``). ``initial_states`` (one, or one per
    simulator) replace the problems' initial states; ``visited_states`` count as
    visited for loop avoidance (``avoid_loops``: an action returning to a visited state
    is masked unless it is the only way on); ``max_steps`` bounds the plan length;
    ``stop_at_goal`` makes EOS the only choice once the goal holds.

    Works with greedy search, sampling, beam search and left-padded batches (all rows'
    generated text starts at the padded prompt length). The prompt length is taken
    from the first call unless ``prompt_length`` is given; a call whose length is not
    the previous one plus one starts a new generation, so one processor serves
    consecutive ``generate`` calls (pass ``prompt_length`` for loops that add several
    tokens per step). A finished row (EOS or PAD) may only take EOS.

    Example, with the bundled model (every generated line is an applicable action):

    >>> import torch
    >>> from gideon_cd.lm.loading import load_model
    >>> from gideon_cd.lm.prompts import build_prompt
    >>> from gideon_cd.pddl.plan_text import parse_plan
    >>> from gideon_cd.pddl.simulator import Simulator
    >>> from gideon_cd.pddl.task import load_task
    >>> from gideon_cd.pddl.validate import replay
    >>> from gideon_cd.resources import domain_path, domains_dir
    >>> loaded = load_model(None)
    >>> task = load_task(domain_path("joint_bar"), domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl")
    >>> sim = Simulator(task)
    >>> inputs = loaded.tokenizer([build_prompt(task, loaded.prompt_format)], return_tensors="pt")
    >>> constraint = StateConstraintProcessor(loaded.tokenizer, [sim], num_beams=2)
    >>> with torch.inference_mode():
    ...     out = loaded.model.generate(
    ...         **inputs, logits_processor=[constraint], num_beams=2, do_sample=False, max_new_tokens=40,
    ...         pad_token_id=loaded.tokenizer.pad_token_id,
    ...     )
    >>> text = loaded.tokenizer.decode(out[0, inputs["input_ids"].shape[1] :], skip_special_tokens=True)
    >>> actions = parse_plan(text[: text.rfind("\\n") + 1]).actions
    >>> len(actions) >= 1 and replay(sim, actions).failure is None
    True
    """

    def __init__(  # noqa: PLR0913 -- the constraint's public keyword options
        self,
        tokenizer,
        simulators: Simulator | Sequence[Simulator],
        *,
        num_beams: int = 1,
        num_return_sequences: int = 1,
        initial_states: State | Sequence[State | None] | None = None,
        prompt_length: int | None = None,
        max_steps: int = 10**9,
        stop_at_goal: bool = True,
        avoid_loops: bool = True,
        visited_states: Sequence[State] = (),
    ) -> None:
        self.per_prompt = isinstance(simulators, Sequence)
        sims = list(simulators) if self.per_prompt else [simulators]
        if initial_states is None or isinstance(initial_states, frozenset):  # State is a frozenset
            states = [initial_states] * len(sims)
        else:
            states = list(initial_states)
        if not sims or len(states) != len(sims):
            raise ModelError(f"{len(sims)} simulators and {len(states)} initial states: give one state per simulator")
        self.trees = [
            PlanTree(
                s, st, max_steps=max_steps, stop_at_goal=stop_at_goal, avoid_loops=avoid_loops, visited=visited_states
            )
            for s, st in zip(sims, states)
        ]
        self.rows_per_prompt = max(1, num_beams, num_return_sequences)
        self.constraint = TokenConstraint(tokenizer)
        self.vocab = self.constraint.vocab
        self.eos_id = self.constraint.eos_id
        self.prompt_length = prompt_length
        self.reset()

    def reset(self) -> None:
        """Forget the rows of the previous ``generate`` call."""
        self._start: int | None = None
        self._last_len = -1
        self._known: dict[tuple[int, bytes], Cursor] = {}  # (prompt, generated tokens) -> cursor
        self._cursors: list[Cursor] = []

    @property
    def cursors(self) -> list[Cursor]:
        """The rows' cursors after the last call (row order of that call)."""
        return list(self._cursors)

    def __call__(self, input_ids: torch.LongTensor, scores: torch.FloatTensor) -> torch.FloatTensor:
        length = input_ids.shape[1]
        if self._start is None or length != self._last_len + 1:
            self.reset()
            self._start = self.prompt_length if self.prompt_length is not None else length
        self._last_len = length
        self._cursors = self._follow(input_ids)
        allowed = self.constraint.allowed
        return masked_scores(scores, [allowed(c) for c in self._cursors])

    def _prompt_of(self, row: int) -> int:
        return row // self.rows_per_prompt if self.per_prompt else 0

    def _follow(self, input_ids: torch.Tensor) -> list[Cursor]:
        """Each row's cursor: its parent row of the previous step advanced by one token, else a replay.

        One row after one row is its own parent (nothing to compare: inside ``generate``
        each call starts with the caches cold from the forward pass, where reading the
        last token alone costs a fraction of converting the rows). Otherwise rows are
        matched on their generated tokens as bytes, one dict probe a row: greedy search
        and sampling keep the row order, beam search reorders rows within a prompt.
        """
        batch = input_ids.shape[0]
        if self.per_prompt and batch != len(self.trees) * self.rows_per_prompt:
            raise ModelError(
                f"{batch} rows for {len(self.trees)} prompts of {self.rows_per_prompt} rows each: pass the "
                "num_beams and num_return_sequences of generate to StateConstraintProcessor"
            )
        if batch == 1 and len(self._cursors) == 1:
            (token,) = input_ids[:, -1].tolist()
            return [self.constraint.advance(self._cursors[0], token)]
        if not (input_ids.is_cpu and input_ids.dtype is torch.int64):
            input_ids = input_ids.to("cpu", torch.int64)
        generated = input_ids.numpy()[:, self._start :]
        data = generated.tobytes()  # one copy; a row's tokens are then a bytes slice
        width = len(data) // batch if batch else 0
        known, advance = self._known, self.constraint.advance
        now: dict[tuple[int, bytes], Cursor] = {}
        cursors = []
        for r in range(batch):
            prompt, tokens = self._prompt_of(r), data[r * width : (r + 1) * width]
            parent = known.get((prompt, tokens[:-8])) if tokens else None
            if parent is not None:
                cursor = advance(parent, int.from_bytes(tokens[-8:], _BYTE_ORDER, signed=True))
            else:
                cursor = self.constraint.replay(self.trees[prompt], generated[r].tolist())
            now[(prompt, tokens)] = cursor
            cursors.append(cursor)
        self._known = now
        return cursors
