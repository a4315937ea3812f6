"""Search mode: best-first search over states, the model's log-probabilities of the applicable actions as its guide.

Each expanded node costs one batched forward pass that scores every applicable
action leading to a state not expanded yet, by teacher forcing: the context is
what the model sees there (a ``step`` model: the step prompt of the node's state;
a whole-plan model, ``compact`` or ``gideon``: the prompt of the initial state
followed by the plan so far) and each candidate is the action's canonical line
``(name a b)\\n``, tokenized apart from the prompt exactly as training did
(:func:`gideon_cd.lm.training.encode_sample`). A node's cost is the negative
log-probability of its path: the sum of its lines' for a ``step`` model, the whole
plan text's for a whole-plan model.

The search dives first: from the node just expanded it goes on to the child that
token-by-token greedy decoding would have written (the argmax token at each
position among the lines still possible, what ``state`` mode at temperature 0
picks, among the helpful actions where state mode prunes to them), while that child's
state is new, pushing its siblings onto the open list (pruned ones too, so pruning
changes the order of the search, never what it can reach);
when a dive ends (a dead end, or every child's state already expanded) it pops the
cheapest open node and dives from there. So when greedy ``state`` mode reaches the
goal with a ``step`` model without returning to a state it visited (its loop
avoidance allows that when no action leads to a new state; search never does), search
follows exactly its path, one expansion a step, at no extra cost. (Greedy is
compared over the lines' canonical tokenizations; a model that prefers another
split of the same text may make state mode choose differently.)

A state is expanded again only when it is reached by a strictly shorter path, so
with ``max_steps`` the search is complete within that bound: it ends ``solved``,
``unsolvable`` (see :func:`search_plan`), ``timeout``, ``node-limit`` or
``cancelled``, never at a silent step limit.

Anytime (``anytime=True``): the first plan found does not end the search. The same
open list and closed set go on, restricted to what could give a shorter plan: with
a best plan of ``B`` actions, a node of depth ``B`` or more is dropped when popped,
and a node is expanded only when ``depth + 1 < B`` (a child of depth ``B - 1`` may
still be a goal). Each goal reached is then strictly shorter than the best and
becomes the best. The search ends at ``time_limit``, ``max_nodes``, ``stop_event``
or when the open list runs out; with a plan it is ``solved`` whatever ended it, and
every plan found is in ``SearchStats.improvements``. With a plan in hand it starts
no expansion when less time is left than its slowest one took, so that the plan
comes back within ``time_limit`` (a benchmark counts a later one as a timeout).

When the open list runs out, no shorter plan exists at all (``SearchStats.shortest``).
By induction on ``d``: every non-goal state whose shortest distance from the start
is ``d``, with ``d + 1 < B``, was expanded at depth ``d``. Its predecessor on a
shortest path was expanded at ``d - 1``, which generated it at depth ``d`` unless it
was already expanded at ``d`` (the closed set only refuses a child expanded at a
depth no greater, and a state is expanded again when reached strictly shallower);
that node was popped before the list ran out, and no bound dropped it (``d < B``,
``d + 1 < B`` and ``d < B <= max_steps``, ``B`` only ever decreasing). So a plan of
``k < B`` actions would have had its last state generated at depth ``k`` and tested
as a goal. Nothing is streamed before the end either: the best plan's steps come at
once when the search stops, as without anytime.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gideon_cd.errors import GideonError, InternalError, ModelError, WorkStopped
from gideon_cd.lm.context import PlanContext
from gideon_cd.lm.loading import is_lite
from gideon_cd.lm.prompts import STEPWISE_FORMATS, answer_ids, build_prompt, helpful_set, prompt_ids
from gideon_cd.lm.results import PlannedStep, PlanResult, Status
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.plan_text import format_plan
from gideon_cd.pddl.state import State
from gideon_cd.pddl.validate import replay


@dataclass(frozen=True)
class Improvement:
    """One plan a search found: its length, and when (seconds since the plan began, nodes expanded by then)."""

    steps: int
    elapsed_s: float
    nodes_expanded: int

    def to_dict(self) -> dict[str, Any]:
        return {"steps": self.steps, "elapsed_s": round(self.elapsed_s, 6), "nodes_expanded": self.nodes_expanded}


@dataclass(frozen=True)
class SearchStats:
    """What a search cost: nodes, forward passes, and where the time went; the plans it found, in order."""

    nodes_expanded: int  # states whose successors were generated (again when reached by a shorter path)
    nodes_generated: int  # children built (each applicable action to a state not expanded at a smaller depth)
    model_calls: int  # batched forward passes, one per expanded node with at least one new child
    model_s: float  # building the prompts and tokens, and the forward passes
    simulator_s: float  # applicable actions, successor states, goal tests
    max_nodes: int  # the node limit the search ran under
    depth_limited: bool  # max_steps stopped the search at a state with applicable actions
    anytime: bool = False  # the search went on after its first plan, for shorter ones
    improvements: tuple[Improvement, ...] = ()  # every plan found, the first included, each shorter than the last
    shortest: bool = False  # anytime only: the open list ran out, so no shorter plan than the result's exists

    def to_dict(self) -> dict[str, Any]:
        return {
            "nodes_expanded": self.nodes_expanded,
            "nodes_generated": self.nodes_generated,
            "model_calls": self.model_calls,
            "model_s": round(self.model_s, 6),
            "simulator_s": round(self.simulator_s, 6),
            "max_nodes": self.max_nodes,
            "depth_limited": self.depth_limited,
            "anytime": self.anytime,
            "improvements": [i.to_dict() for i in self.improvements],
            "shortest": self.shortest,
        }


def search_plan(context: PlanContext) -> Iterator[PlannedStep | PlanResult]:
    """Search a plan from ``context.state`` (``None``: the problem's init); yield its steps once found, then the result.

    Nothing is streamed while the search runs: until the goal is reached any prefix
    may still be abandoned, so a step is only safe to execute once the whole plan is
    found. Then every :class:`PlannedStep` comes at once (all with the same
    ``elapsed_s``), followed by the :class:`PlanResult`; a search that ends without a
    plan yields only the result, with no actions.

    Statuses: ``solved``; ``unsolvable``: every state reachable from the initial one
    within ``max_steps`` actions was expanded and none is a goal, so no plan of at
    most ``max_steps`` actions exists (when ``result.search.depth_limited`` is false,
    the bound cut nothing off and no plan exists at all; when it is true, a longer
    plan may exist); ``timeout`` (``options.time_limit``), ``node-limit``
    (``options.max_nodes`` expansions), ``cancelled`` (``context.stop_event``).
    ``options.anytime``: after the first plan, search on for shorter ones until one
    of those limits or the end of the open list (see the module docstring); the result
    is the shortest plan found, ``solved`` however the search ended, and it is still
    streamed only at the end.
    ``options.temperature`` > 0 divides the logits before the log-softmax (a flatter
    guide); the search itself is deterministic. ``avoid_loops`` does not apply: the
    closed set already keeps every path free of repeated states.
    """
    options = context.options
    if options.generate:
        raise GideonError(f"search mode takes no generate options, got {', '.join(sorted(options.generate))}")
    if not options.stop_at_goal:
        raise GideonError("search mode ends at the goal: stop_at_goal=False is not supported")
    if options.max_nodes < 0:
        raise GideonError(f"max_nodes must be >= 0, got {options.max_nodes}")
    yield from _Search(context).run()


@dataclass(eq=False, slots=True)
class _Node:
    """A state reached by a path: ``cost`` is the path's negative log-probability under the model."""

    state: State
    depth: int
    cost: float
    parent: _Node | None = None
    action: GroundAction | None = None

    def plan(self) -> list[GroundAction]:
        actions = []
        node: _Node | None = self
        while node is not None and node.action is not None:
            actions.append(node.action)
            node = node.parent
        return actions[::-1]


PACKED_ANSWER_TOKENS = 1024  # answer tokens one forward pass scores at most (see _Scorer.token_logprobs)


class _Scorer:
    """Log-probabilities of candidate answers after one shared prompt, all in one batched forward pass."""

    def __init__(self, loaded, temperature: float) -> None:
        self.model, self.tokenizer, self.device = loaded.model, loaded.tokenizer, loaded.device
        attention = str(getattr(getattr(self.model, "config", None), "_attn_implementation", None) or "")
        if "flash" in attention:  # flash kernels take no custom mask: packed answers would see each other
            raise ModelError(f"search mode needs sdpa or eager attention, the model uses {attention}")
        self.temperature = temperature if temperature and temperature > 0 else 1.0
        self.calls = 0
        self.lite = is_lite(loaded)  # the numpy runtime (gideon_cd.lm.lite) scores the same packed row

    def _torch_logprobs(self, ids: list[int], positions: list[int], visible: np.ndarray, keep: int) -> np.ndarray:
        """Log-softmax of the last ``keep`` positions' logits, from one forward pass with the tree mask ``visible``."""
        import torch

        dtype = getattr(self.model, "dtype", torch.float32)
        mask = torch.zeros(visible.shape, dtype=dtype).masked_fill(~torch.from_numpy(visible), torch.finfo(dtype).min)
        with torch.inference_mode():
            out = self.model(
                input_ids=torch.tensor([ids], device=self.device),
                attention_mask=mask[None, None].to(self.device),
                position_ids=torch.tensor([positions], device=self.device),
                logits_to_keep=keep,
            )
            return torch.log_softmax(out.logits[0].float() / self.temperature, dim=-1).cpu().numpy()

    def prompt_ids(self, text: str) -> list[int]:
        return prompt_ids(self.tokenizer, text)

    def answer_ids(self, text: str) -> list[int]:
        return answer_ids(self.tokenizer, text)

    def token_logprobs(
        self, prompt: list[int], answers: Sequence[list[int]], between: Callable[[], None] | None = None
    ) -> list[list[float]]:
        """For each answer, the log-probability of each of its tokens given the prompt and its earlier tokens.

        Answers go :data:`PACKED_ANSWER_TOKENS` tokens at most a forward pass (:meth:`packed_logprobs`), and
        ``between`` (the plan's budget check) runs before every pass but the first, so that a state with
        thousands of applicable actions neither overstays the time limit in one pass nor pays for
        one row's quadratic mask and attention: 2,049 answers of childsnack at 4x its training sizes
        took 24 s as one row.
        """
        result: list[list[float]] = []
        for chunk in _chunks(answers, PACKED_ANSWER_TOKENS):
            if result and between is not None:
                between()
            result.extend(self.packed_logprobs(prompt, chunk))
        return result

    def packed_logprobs(self, prompt: list[int], answers: Sequence[list[int]]) -> list[list[float]]:
        """:meth:`token_logprobs` of ``answers`` in one forward pass over one packed row.

        The row holds the prompt and the answers' common first tokens once, then each
        answer's remaining tokens, each attending to the shared part and its own earlier
        tokens only, at the positions it would have alone (a tree attention mask). The
        shared context is computed once, not once per answer.
        """
        common = _common_prefix(answers)
        shared = prompt + list(answers[0][:common])
        tails = [list(a[common:]) for a in answers]
        starts = list(itertools.accumulate((len(t) for t in tails[:-1]), initial=len(shared)))
        total = starts[-1] + len(tails[-1])
        positions = list(range(len(shared))) + [len(shared) + j for t in tails for j in range(len(t))]
        visible = np.tri(total, dtype=bool)
        for start, tail in zip(starts, tails):
            visible[start + len(tail) :, start : start + len(tail)] = False  # later answers never see this one
        ids = shared + [token for tail in tails for token in tail]
        keep = total - len(prompt) + 1  # positions len(prompt)-1 .. end predict every answer token
        try:
            if self.lite:
                logits = self.model.packed_logits(ids, positions, visible, keep) / np.float32(self.temperature)
                logprobs = logits - _logsumexp(logits)
            else:
                logprobs = self._torch_logprobs(ids, positions, visible, keep)
        except Exception as exc:  # the model's own failure (a context too long, say), never bad input
            raise InternalError(f"scoring failed: {type(exc).__name__}: {exc}") from exc
        self.calls += 1
        offset = len(prompt) - 1  # index in the kept logits = position in the row - offset

        def at(position: int, token: int) -> float:
            return float(logprobs[position - offset, token])

        head = [at(len(prompt) - 1 + j, token) for j, token in enumerate(shared[len(prompt) :])]
        result = []
        for start, tail in zip(starts, tails):
            before = [len(shared) - 1] + list(range(start, start + len(tail) - 1))  # where each tail token is predicted
            result.append(head + [at(p, t) for p, t in zip(before, tail)])
        return result


def _chunks(answers: Sequence[list[int]], tokens: int) -> Iterator[Sequence[list[int]]]:
    """``answers`` in order, in runs of at most ``tokens`` tokens together (one answer, however long, at least)."""
    start, used = 0, 0
    for i, answer in enumerate(answers):
        if i > start and used + len(answer) > tokens:
            yield answers[start:i]
            start, used = i, 0
        used += len(answer)
    if start < len(answers):
        yield answers[start:]


def _logsumexp(logits: np.ndarray) -> np.ndarray:
    top = logits.max(axis=-1, keepdims=True)
    return top + np.log(np.exp(logits - top).sum(axis=-1, keepdims=True))


def _common_prefix(answers: Sequence[Sequence[int]]) -> int:
    """How many first tokens every answer shares, leaving each at least one of its own."""
    limit = min(len(a) for a in answers) - 1
    count = 0
    while count < limit and all(a[count] == answers[0][count] for a in answers):
        count += 1
    return count


def greedy_choice(answers: Sequence[Sequence[int]], logprobs: Sequence[Sequence[float]]) -> int:
    """The index of the answer token-by-token greedy decoding writes when only these answers are allowed.

    At each position it keeps the answers whose next token is the most probable one
    among the answers still possible (what a constrained argmax decoder does).
    """
    alive = list(range(len(answers)))
    pos = 0
    while len(alive) > 1:
        best, best_lp = None, -math.inf
        for i in alive:
            if pos < len(answers[i]) and logprobs[i][pos] > best_lp:
                best, best_lp = answers[i][pos], logprobs[i][pos]
        if best is None:
            break
        alive = [i for i in alive if pos < len(answers[i]) and answers[i][pos] == best]
        pos += 1
    return alive[0]


class _Search:
    """One best-first search with greedy dives; counters for :class:`SearchStats`."""

    def __init__(self, context: PlanContext):
        loaded, sim, options = context.loaded, context.sim, context.options
        self.loaded, self.sim, self.options, self.start = loaded, sim, options, context.start
        self.mode, self.stop_event, self.max_nodes = context.mode, context.stop_event, options.max_nodes
        self.constant_facts = context.constant_facts  # the prompts' left-out static facts (None: no static line)
        self.given = context.state
        self.initial = sim.initial_state if context.state is None else context.state
        self.stepwise = loaded.prompt_format in STEPWISE_FORMATS
        # dives choose as state mode does, pruned to the helpful actions; every other child is still pushed
        self.pruned = self.stepwise and context.prune_line
        self.scorer = _Scorer(loaded, options.temperature)
        self.closed: dict[State, int] = {}  # state -> the smallest depth it was expanded at
        self.open: list[tuple[float, int, _Node]] = []
        self.order = itertools.count()  # ties in cost: first pushed, first popped
        self.expanded = self.generated = 0
        self.model_s = self.simulator_s = 0.0
        self.depth_limited = False
        self.best: _Node | None = None  # anytime: the shortest goal node found so far
        self.improvements: list[Improvement] = []
        self.shortest = False  # anytime: the open list ran out with a plan
        self.slowest = 0.0  # seconds of the slowest expansion so far (anytime keeps that much time in hand)
        self._plan_prompt: list[int] | None = None  # whole-plan models: the initial state's prompt tokens

    def run(self) -> Iterator[PlannedStep | PlanResult]:
        status, found = self._search()
        actions = [] if found is None else found.plan()
        now = time.monotonic() - self.start
        for i, action in enumerate(actions):
            yield PlannedStep(i, action, now)
        report = replay(self.sim, actions, self.initial)
        yield PlanResult(
            actions=actions,
            status=status,
            report=report,
            tokens_generated=0,
            time_to_first_action_s=now if actions else None,
            total_time_s=time.monotonic() - self.start,
            action_times_s=[now] * len(actions),
            mode=self.mode,
            text=format_plan(actions),
            from_state="problem" if self.given is None else "given",
            search=self.stats(),
        )

    def stats(self) -> SearchStats:
        return SearchStats(
            nodes_expanded=self.expanded,
            nodes_generated=self.generated,
            model_calls=self.scorer.calls,
            model_s=self.model_s,
            simulator_s=self.simulator_s,
            max_nodes=self.max_nodes,
            depth_limited=self.depth_limited,
            anytime=self.options.anytime,
            improvements=tuple(self.improvements),
            shortest=self.shortest,
        )

    def _search(self) -> tuple[Status, _Node | None]:
        node: _Node | None = _Node(self.initial, 0, 0.0)
        while True:
            if node is None:
                node = self._pop()
                if node is None:
                    self.shortest = self.best is not None
                    return (Status.UNSOLVABLE, None) if self.best is None else (Status.SOLVED, self.best)
            if self._goal(node.state):
                self._found(node)
                if not self.options.anytime:
                    return Status.SOLVED, node
                node = None  # a plan through a goal is longer than the plan ending there: never expanded
                continue
            if self.best is not None and node.depth + 1 >= self.best.depth:
                node = None  # its children could not be shorter than the best plan
                continue
            stop = self._stop_reason()
            if stop is not None:
                return (stop, None) if self.best is None else (Status.SOLVED, self.best)
            began = time.monotonic()
            try:  # a stepwise prompt's helpful line grounds and evaluates the task, under the plan's budget
                node = self._expand(node)
            except WorkStopped as exc:  # out of time or cancelled meanwhile: as _stop_reason would say next
                return (Status(exc.status), None) if self.best is None else (Status.SOLVED, self.best)
            self.slowest = max(self.slowest, time.monotonic() - began)

    def _found(self, node: _Node) -> None:
        """Record a goal node (anytime: each one reached is shorter than the best, by the bounds on depth)."""
        if self.best is not None and node.depth >= self.best.depth:
            raise InternalError(f"anytime search reached a goal at depth {node.depth}, best {self.best.depth}")
        self.best = node
        self.improvements.append(Improvement(node.depth, time.monotonic() - self.start, self.expanded))

    def _stop_reason(self) -> Status | None:
        opts = self.options
        if self.stop_event is not None and self.stop_event.is_set():
            return Status.CANCELLED
        if opts.time_limit is not None:
            left = opts.time_limit - (time.monotonic() - self.start)
            if left < 0 or (self.best is not None and left < self.slowest):
                return Status.TIMEOUT  # anytime with a plan in hand: stop while there is time to hand it back
        if self.expanded >= self.max_nodes:
            return Status.NODE_LIMIT
        return None

    def _pop(self) -> _Node | None:
        """The cheapest open node whose state was not expanded at its depth or less (anytime: and that is
        shallower than the best plan, so that it could end a shorter one)."""
        bound = math.inf if self.best is None else self.best.depth
        while self.open:
            node = heapq.heappop(self.open)[2]
            if node.depth < bound and self.closed.get(node.state, math.inf) > node.depth:
                return node
        return None

    def _goal(self, state: State) -> bool:
        began = time.monotonic()
        reached = self.sim.goal_reached(state)
        self.simulator_s += time.monotonic() - began
        return reached

    def _expand(self, node: _Node) -> _Node | None:
        """Expand ``node``: push its new children, and return the one to dive into (``None``: the dive ends)."""
        began = time.monotonic()
        if node.depth >= self.options.max_steps:
            self.depth_limited = self.depth_limited or bool(self.sim.applicable(node.state))
            self.simulator_s += time.monotonic() - began
            return None
        self.closed[node.state] = node.depth
        self.expanded += 1
        children = [
            (action, child)
            for action, child in self.sim.successors(node.state)
            if self.closed.get(child, math.inf) > node.depth + 1
        ]
        self.simulator_s += time.monotonic() - began
        if not children:
            return None
        self.generated += len(children)
        began = time.monotonic()
        costs, dive = self._score(node, [a for a, _ in children])
        self.model_s += time.monotonic() - began
        chosen = None
        for i, ((action, state), cost) in enumerate(zip(children, costs)):
            child = _Node(state, node.depth + 1, cost, node, action)
            if i == dive:
                chosen = child
            else:
                heapq.heappush(self.open, (cost, next(self.order), child))
        return chosen

    def _score(self, node: _Node, actions: list[GroundAction]) -> tuple[list[float], int]:
        """Each child's path cost, and which child greedy decoding picks (one forward pass)."""
        task, fmt = self.sim.task, self.loaded.prompt_format
        if self.stepwise:
            prompt = self.scorer.prompt_ids(
                build_prompt(task, fmt, node.state, self.sim, constant_facts=self.constant_facts)
            )
            prefix, base = "", node.cost  # a step's lines add up along the path
        else:
            if self._plan_prompt is None:
                self._plan_prompt = self.scorer.prompt_ids(
                    build_prompt(task, fmt, self.given, constant_facts=self.constant_facts)
                )
            prompt = self._plan_prompt
            prefix, base = format_plan(node.plan()), 0.0  # the whole plan text is scored at once
        answers = [self.scorer.answer_ids(prefix + format_plan([a])) for a in actions]
        logprobs = self.scorer.token_logprobs(
            prompt, answers, lambda: self.sim.budget.check("scoring a state's actions")
        )
        among = list(range(len(actions)))
        if self.pruned:
            preferred = helpful_set(self.sim, fmt, node.state) or ()
            among = [i for i in among if actions[i] in preferred] or among
        dive = among[greedy_choice([answers[i] for i in among], [logprobs[i] for i in among])]
        return [base - sum(lps) for lps in logprobs], dive
