"""h_FF over the grounding's arrays: the search's heuristic, compiled instead of one Python step per atom.

:class:`~gideon_cd.planners.relaxed.RelaxedTask` settles one atom at a time in Python, which at 10x the
training sizes costs 10-40 ms a state (blocksworld at 100 blocks: 20,200 operators, 10,301 atoms), most
of the builtin search's time. Here the grounding's operators are CSR arrays (preconditions, adds), and
h_add, the relaxed plan and the helpful actions' ranks are loops over them compiled by numba
(:mod:`gideon_cd.planners.ff_kernels`): about 0.5 ms a state at 100 blocks (numpy a cost level at a time,
which this replaced on 2026-12-24, took 4.7 ms; Python 10-40 ms).

The values are h_add's and h_FF's with one fixed rule for ties: an atom's achiever is the operator of
least cost, then of least index (:func:`reference_evaluate`, a plain fixpoint over the same operators,
is the naive reference the tests hold this to). The search stops once every goal is settled, which
leaves the costs and achievers of every atom below the goals' final. ``RelaxedTask``'s own values, which
the model's prompts show, stop at the goals' first tentative costs and break ties by the order atoms
are settled in, so the two can differ by a tie; the search's plans are checked by replaying them, not
by these values.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable

import numpy as np

from gideon_cd.pddl.logic import GroundAction, GroundAtom
from gideon_cd.planners.ff_kernels import broken_counts, h_add_keys, relaxed_plan
from gideon_cd.planners.relaxed import INF, RelaxedTask

_UNREACHED = np.int64(1) << np.int64(61)  # the key of an atom not reached (above every cost x operator count)


def csr(rows: list[list[int]] | list[tuple[int, ...]]) -> tuple[np.ndarray, np.ndarray]:
    """Row pointers and column indices of ``rows`` (a list of int sequences) as int64 arrays."""
    lengths = np.fromiter((len(r) for r in rows), dtype=np.int64, count=len(rows))
    pointers = np.zeros(len(rows) + 1, dtype=np.int64)
    np.cumsum(lengths, out=pointers[1:])
    flat = np.fromiter((i for r in rows for i in r), dtype=np.int64, count=int(pointers[-1]))
    return pointers, flat


def gather(pointers: np.ndarray, flat: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The entries of CSR ``rows`` one after the other, and each row's length."""
    starts = pointers[rows]
    lengths = pointers[rows + 1] - starts
    total = int(lengths.sum())
    if not total:
        return flat[:0], lengths
    offsets = np.repeat(starts - (np.cumsum(lengths) - lengths), lengths)
    return flat[offsets + np.arange(total, dtype=np.int64)], lengths


class ArrayRelaxation:
    """h_FF and helpful actions of one :class:`RelaxedTask`'s operators, from compiled loops (module docstring)."""

    def __init__(self, relaxed: RelaxedTask) -> None:
        self.relaxed = relaxed
        self.atom_id, self.budget = relaxed.atom_id, relaxed.budget
        self.ops, self.actions = relaxed.ops, relaxed.actions
        self.n_atoms, self.n_ops = len(relaxed.atoms), len(relaxed.ops)
        self.width = np.int64(max(1, self.n_ops))  # key = cost * width + achiever
        self.pre_count = np.asarray(relaxed.op_pre_count, dtype=np.int64)
        self.add_ptr, self.add_idx = csr(relaxed.op_adds)
        self.full = csr(relaxed.pre_of)
        live = relaxed._live_pre_of
        self.live = self.full if live is relaxed.pre_of else csr(live)
        self.goals = np.asarray(relaxed.goal_ids, dtype=np.int64)
        self.no_pre = np.asarray(relaxed.no_pre_ops, dtype=np.int64)
        self.op_pre_ptr, self.op_pre_idx = csr([op.pre for op in relaxed.ops])
        self.op_action = np.fromiter((op.action for op in relaxed.ops), dtype=np.int64, count=self.n_ops)
        self.is_goal = np.zeros(self.n_atoms, dtype=np.bool_)
        self.is_goal[self.goals] = True
        self._levels = 256  # h_add_keys' buckets, one per cost; grown when a task's costs go past them

    def state_ids(self, state: Iterable[GroundAtom]) -> np.ndarray:
        """The atom ids of ``state``'s atoms that the grounding knows (static ones are not atoms here)."""
        get = self.atom_id.get
        return np.fromiter((i for i in map(get, state) if i is not None), dtype=np.int64)

    def keys(self, state: Iterable[GroundAtom]) -> np.ndarray:
        """Per atom: its h_add cost times the operator count plus its achiever (0 for the state's atoms,
        :data:`_UNREACHED` where not reached), final for every atom up to the costliest goal."""
        ids = self.state_ids(state)
        reach = self.relaxed._reach_of_init
        pointers, flat = self.live if reach is not None and all(reach[i] for i in ids.tolist()) else self.full
        while True:
            key, finished = h_add_keys(
                self._levels, ids, self.n_atoms, (self.pre_count, pointers, flat), (self.add_ptr, self.add_idx),
                self.no_pre, self.is_goal, self.width, _UNREACHED,
            )  # fmt: skip
            if finished:
                return key
            self._levels *= 4  # a cost reached the buckets' end: again with more (h_add's costs are sums)

    def broken(self, plan: Iterable[int], own: list[int], deletes: list[tuple[int, ...]]) -> list[int]:
        """Per action ``own[i]`` of the relaxation (deleting the atom ids ``deletes[i]``), how many atoms the relaxed
        plan (``plan``: its operators) still needs that it deletes (:meth:`GroundedSuccessors.ranks
        <gideon_cd.planners.grounded.GroundedSuccessors.ranks>`, whose loop this is)."""
        chosen = np.fromiter(plan, dtype=np.int64)
        delete_ptr, delete_idx = csr(deletes)
        counts = broken_counts(
            chosen, self.add_ptr, self.add_idx, self.op_pre_ptr, self.op_pre_idx, self.op_action, self.is_goal,
            np.asarray(own, dtype=np.int64), delete_ptr, delete_idx,
        )  # fmt: skip
        return counts.tolist()

    def evaluate(self, state: Iterable[GroundAtom]) -> tuple[float, list[GroundAction], set[int]]:
        """h_FF of ``state`` (inf on a relaxed dead end), its helpful actions and the relaxed plan's operators, as
        :meth:`RelaxedTask.evaluate_plan` gives them but with this module's ties (see the module docstring)."""
        if self.relaxed.goal_unreachable:
            return INF, [], set()
        self.budget.check("computing h_FF")
        if not len(self.goals):
            return 0.0, [], set()
        key = self.keys(state)
        if int(key[self.goals].max()) >= _UNREACHED:
            return INF, [], set()
        h, chosen, helpful = relaxed_plan(
            key, self.width, self.goals, self.op_pre_ptr, self.op_pre_idx, self.op_action, len(self.actions)
        )
        names = self.actions
        return float(h), [names[a] for a in sorted(helpful.tolist())], set(chosen.tolist())


def relaxed_plan_value(
    relaxed: RelaxedTask, cost: list[int], achiever: list[int]
) -> tuple[float, list[GroundAction], set[int]]:
    """h_FF (the relaxed plan's distinct actions), the helpful actions and the relaxed plan's operators from each
    atom's cost and achiever (costs 0: the state's atoms, no achiever used); the plan goes back from the goals."""
    ops = relaxed.ops
    chosen = relaxed._relaxed_plan(cost, achiever)  # the one extraction, back from the goals
    actions = {ops[o].action for o in chosen}
    names = relaxed.actions  # sorted: the order of their indices is theirs (and integers compare faster)
    helpful = [names[a] for a in sorted(ops[o].action for o in chosen if all(cost[q] == 0 for q in ops[o].pre))]
    return float(len(actions)), helpful, chosen


def reference_evaluate(relaxed: RelaxedTask, state: Iterable[GroundAtom]) -> tuple[float, list[GroundAction], set[int]]:
    """The naive reference of :meth:`ArrayRelaxation.evaluate` (costs and achievers by :func:`reference_costs`)."""
    if relaxed.goal_unreachable:
        return INF, [], set()
    best = reference_costs(relaxed, state)
    if any(best[g][0] == INF for g in relaxed.goal_ids):
        return INF, [], set()
    return relaxed_plan_value(relaxed, [-1 if c == INF else int(c) for c, _ in best], [o for _, o in best])


def reference_costs(relaxed: RelaxedTask, state: Iterable[GroundAtom]) -> list[tuple[float, int]]:
    """Each atom's (h_add cost, achiever) by a plain Dijkstra over atoms (a heap of (cost, atom)): an operator whose
    preconditions are all settled offers 1 + their costs to what it adds, and an atom keeps the least
    (cost, operator) offered; (0, -1) for the state's atoms, (inf, -1) for those not reached."""
    best: list[tuple[float, int]] = [(INF, -1)] * len(relaxed.atoms)
    heap: list[tuple[float, int]] = []
    for atom in state:
        i = relaxed.atom_id.get(atom)
        if i is not None and best[i][0]:
            best[i] = (0, -1)
            heap.append((0, i))
    remaining, total, settled = list(relaxed.op_pre_count), [0] * len(relaxed.ops), [False] * len(relaxed.atoms)

    def offer(o: int, cost: float) -> None:
        for q in relaxed.ops[o].adds:
            if (cost, o) < best[q]:
                best[q] = (cost, o)
                heapq.heappush(heap, (cost, q))

    for o in relaxed.no_pre_ops:
        offer(o, 1)
    heapq.heapify(heap)
    while heap:
        c, p = heapq.heappop(heap)
        if settled[p] or c != best[p][0]:
            continue
        settled[p] = True
        for o in relaxed.pre_of[p]:
            remaining[o] -= 1
            total[o] += c
            if not remaining[o]:
                offer(o, total[o] + 1)
    return best
