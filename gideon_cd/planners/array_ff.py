"""h_FF over the grounding's arrays: the search's heuristic, compiled instead of one Python step per atom.

:class:`~gideon_cd.planners.relaxed.RelaxedTask` settles one atom at a time in Python, which at 10x the
training sizes costs 10-40 ms a state (blocksworld at 100 blocks: 20,200 operators, 10,301 atoms), most
of the builtin search's time. Here the grounding's operators are CSR arrays (preconditions, adds), and
h_add, the relaxed plan and the helpful actions' ranks are loops over them compiled by numba
(:mod:`gideon_cd.planners.ff_kernels`): about 0.8 ms a state at 100 blocks (numpy a cost level at a time,
which this replaced on 2026-12-24, took 4.7 ms; Python 10-40 ms).

The values are :class:`RelaxedTask`'s exactly (the same atom order, achievers on ties and stopping point), so the
search and the model's prompts get the same h_FF, helpful actions and relaxed plan whichever computed them;
``RelaxedTask``'s Python loop is the readable reference that the tests hold these to.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from gideon_cd.pddl.logic import GroundAction, GroundAtom
from gideon_cd.planners.ff_kernels import broken_counts, h_add, relaxed_plan
from gideon_cd.planners.relaxed import INF, UNREACHED, RelaxedTask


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
        self._levels = 256  # h_add's buckets, one per cost; grown when a task's costs go past them

    def state_ids(self, state: Iterable[GroundAtom]) -> np.ndarray:
        """The atom ids of ``state``'s atoms that the grounding knows (static ones are not atoms here)."""
        get = self.atom_id.get
        return np.fromiter((i for i in map(get, state) if i is not None), dtype=np.int64)

    def costs(self, state: Iterable[GroundAtom]) -> tuple[np.ndarray, np.ndarray]:
        """Each atom's h_add cost (:data:`~gideon_cd.planners.relaxed.UNREACHED`: none) and achiever (-1: none) from
        ``state``, as :meth:`RelaxedTask._h_add` gives them (:func:`~gideon_cd.planners.ff_kernels.h_add`)."""
        ids = self.state_ids(state)
        reach = self.relaxed._reach_of_init
        pointers, flat = self.live if reach is not None and all(reach[i] for i in ids.tolist()) else self.full
        while True:
            cost, achiever, finished = h_add(
                self._levels, ids, self.n_atoms, (self.pre_count, pointers, flat), (self.add_ptr, self.add_idx),
                self.no_pre, self.is_goal, UNREACHED,
            )  # fmt: skip
            if finished:
                return cost, achiever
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
        """h_FF of ``state`` (inf on a relaxed dead end), its helpful actions and the relaxed plan's operators:
        :meth:`RelaxedTask.evaluate_plan`'s values, computed by the compiled loops."""
        if self.relaxed.goal_unreachable:
            return INF, [], set()
        self.budget.check("computing h_FF")
        cost, achiever = self.costs(state)
        if len(self.goals) and int(cost[self.goals].max()) == UNREACHED:
            return INF, [], set()
        h, chosen, helpful = relaxed_plan(
            cost, achiever, self.goals, self.op_pre_ptr, self.op_pre_idx, self.op_action, len(self.actions)
        )
        names = self.actions
        return float(h), [names[a] for a in helpful.tolist()], set(chosen.tolist())
