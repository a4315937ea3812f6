"""The state constraint: a ``transformers`` logits processor that only lets executable plans through.

Two parts, apart:

- :class:`~gideon_cd.decoding.constraint.TokenConstraint` (in its own torch-free module)
  says which token ids may come next: a :class:`~gideon_cd.decoding.constraint.Cursor`
  is where a row is in the plan tree, and each token moves it on.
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
from typing import Unpack

import numpy as np
import torch
from transformers import LogitsProcessor

from gideon_cd.decoding.constraint import Cursor, TokenConstraint
from gideon_cd.decoding.modes import TreeOptions, plan_tree_keywords
from gideon_cd.decoding.plan_tree import PlanTree
from gideon_cd.errors import ModelError
from gideon_cd.pddl.simulator import Simulator, State

_NUMPY_DTYPES = frozenset({torch.float16, torch.float32, torch.float64})
_BYTE_ORDER = sys.byteorder  # of the int64 token ids read from their bytes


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
    simulator) replace the problems' initial states; ``visited_states`` (the states before
    the initial one, repeats included) count as visited for loop avoidance (``avoid_loops``: an
    action returning to a visited state is masked while one to a new state is left, else all but
    those to the least visited states); ``preferred_actions`` prune the first action
    to those of them still allowed, where one is (:class:`~gideon_cd.decoding.plan_tree.PlanTree`);
    ``max_steps`` bounds the plan length;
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

    def __init__(
        self,
        tokenizer,
        simulators: Simulator | Sequence[Simulator],
        *,
        num_beams: int = 1,
        num_return_sequences: int = 1,
        initial_states: State | Sequence[State | None] | None = None,
        prompt_length: int | None = None,
        **tree: Unpack[TreeOptions],
    ) -> None:
        """``tree``: the :class:`~gideon_cd.decoding.modes.TreeOptions` every row's plan tree is built with
        (``max_steps``, ``stop_at_goal``, ``avoid_loops``, ``visited_states``, ``preferred_actions``)."""
        keywords = plan_tree_keywords(type(self).__name__, dict(tree))
        self.per_prompt = isinstance(simulators, Sequence)
        sims = list(simulators) if self.per_prompt else [simulators]
        if initial_states is None or isinstance(initial_states, frozenset):  # State is a frozenset
            states = [initial_states] * len(sims)
        else:
            states = list(initial_states)
        if not sims or len(states) != len(sims):
            raise ModelError(f"{len(sims)} simulators and {len(states)} initial states: give one state per simulator")
        self.trees = [PlanTree(s, st, **keywords) for s, st in zip(sims, states)]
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
