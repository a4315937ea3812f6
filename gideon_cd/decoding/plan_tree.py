"""The prefix cache of the state constraint: a tree of partial plans over simulator states.

A node is the plan so far (the path from the root); it holds the state, the
states visited on the path, and, built on first use, the character trie of the
canonical texts ``(name args)\\n`` of the actions allowed next. Children are
created when the text of their action is complete, from successor states
computed once when the node was expanded, so extending a plan by one action
costs one successor generation in the new state, and every row of a batch or
beam that shares a prefix shares its nodes.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Collection, Iterable
from dataclasses import dataclass

from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.simulator import Simulator, State
from gideon_cd.planners.helpful import allowed_actions


@dataclass(frozen=True, slots=True)
class ActionEnd:
    """Leaf of a continuation trie: the last character (the newline) of ``action``'s line."""

    action: GroundAction
    text: str


Trie = dict  # char -> Trie | ActionEnd


def action_line(action: GroundAction) -> str:
    """The canonical text of one plan line (see :func:`gideon_cd.pddl.plan_text.format_plan`)."""
    return f"{action}\n"


def build_trie(actions: list[GroundAction]) -> Trie:
    """A character trie of the lines of ``actions``; the newline maps to an :class:`ActionEnd`."""
    root: Trie = {}
    for action in actions:
        text = action_line(action)
        node = root
        for ch in text[:-1]:
            node = node.setdefault(ch, {})
        node[text[-1]] = ActionEnd(action, text)
    return root


class PlanNode:
    """One partial plan: its state, depth and (lazily) what may follow it."""

    __slots__ = ("tree", "state", "parent", "depth", "visits", "children", "_trie", "_successors", "masks")

    def __init__(self, tree: PlanTree, state: State, parent: PlanNode | None) -> None:
        self.tree = tree
        self.state = state
        self.parent = parent
        self.depth = 0 if parent is None else parent.depth + 1
        self.visits = dict(tree.visits if parent is None else parent.visits)  # state -> times on the path
        self.visits[state] = self.visits.get(state, 0) + 1
        self.children: dict[GroundAction, PlanNode] = {}
        self._trie: Trie | None = None
        self._successors: dict[GroundAction, State] = {}
        self.masks: dict[int, object] = {}  # id(trie position) -> allowed token ids, filled by the processor

    # --- what may follow -------------------------------------------------------------------------

    @property
    def goal_reached(self) -> bool:
        return self.tree.goal(self.state)

    @property
    def must_end(self) -> bool:
        """Whether only end-of-sequence may follow: goal held (with stop_at_goal), step limit, or dead end."""
        if self.depth >= self.tree.max_steps:
            return True
        if self.goal_reached and self.tree.stop_at_goal:
            return True
        return not self.trie

    @property
    def may_end(self) -> bool:
        """Whether end-of-sequence is allowed here (goal reached, or the plan cannot go on)."""
        return self.goal_reached or self.must_end

    @property
    def trie(self) -> Trie:
        """The continuation trie (empty when the plan must end)."""
        if self._trie is None:
            self._trie = self._expand()
        return self._trie

    def _expand(self) -> Trie:
        tree = self.tree
        if self.depth >= tree.max_steps or (tree.stop_at_goal and self.goal_reached):
            return {}
        if tree.expand_times is not None:
            start = time.perf_counter()
            trie = self._expand_now()
            tree.expand_times.append(time.perf_counter() - start)
            return trie
        return self._expand_now()

    def _expand_now(self) -> Trie:
        tree = self.tree
        sim = tree.sim
        self._successors = dict(sim.successors(self.state))
        preferred = tree.preferred if self.parent is None else ()
        return build_trie(allowed_actions(self._successors, self.visits, tree.avoid_loops, preferred))

    def child(self, action: GroundAction) -> PlanNode:
        """The node after ``action`` (which must be in this node's trie)."""
        node = self.children.get(action)
        if node is None:
            if self._trie is None:
                self._trie = self._expand()
            state = self._successors.get(action)
            if state is None:
                state = self.tree.sim.apply(self.state, action)
            node = self.children[action] = PlanNode(self.tree, state, self)
        return node

    def actions(self) -> list[GroundAction]:
        """The plan from the root to this node."""
        out: list[GroundAction] = []
        node = self
        while node.parent is not None:
            parent = node.parent
            out.append(next(a for a, c in parent.children.items() if c is node))
            node = parent
        return out[::-1]


class PlanTree:
    """Root of the prefix cache for one problem and one initial state.

    ``preferred`` (helpful-action pruning, as FF's): the root's allowed actions are cut to
    those of them in ``preferred`` where at least one is left after loop avoidance, else
    they stay as they are; so pruning never leaves a step without an action where one was
    allowed (it may still lead a plan into a dead end: see
    :func:`gideon_cd.lm.recognition.model_prunes_line`). A stepwise plan passes each step's
    helpful actions here (:func:`gideon_cd.planners.helpful.helpful_set`). What the root allows is
    :func:`gideon_cd.planners.helpful.allowed_actions`, the no-model walk's rule too.
    """

    def __init__(
        self,
        sim: Simulator,
        initial_state: State | None = None,
        *,
        max_steps: int = 10**9,
        stop_at_goal: bool = True,
        avoid_loops: bool = True,
        visited: Iterable[State] = (),
        preferred: Collection[GroundAction] | None = None,
    ) -> None:
        self.sim = sim
        self.visits = dict(Counter(visited))  # states reached before the root, repeats too (loop avoidance counts them)
        self.preferred = frozenset(preferred or ())
        self.max_steps = max_steps
        self.stop_at_goal = stop_at_goal
        self.avoid_loops = avoid_loops
        self._goal: dict[State, bool] = {}
        self.expand_times: list[float] | None = None  # set to a list to time each node expansion (benchmarks)
        self.root = PlanNode(self, sim.initial_state if initial_state is None else State(initial_state), None)

    def goal(self, state: State) -> bool:
        reached = self._goal.get(state)
        if reached is None:
            reached = self._goal[state] = self.sim.goal_reached(state)
        return reached
