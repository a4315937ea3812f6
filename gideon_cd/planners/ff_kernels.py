"""The compiled inner loops of :mod:`gideon_cd.planners.array_ff`: h_add to every goal, and the relaxed plan.

Both are plain loops over the grounding's CSR arrays, compiled by numba on first use (and cached on disk
beside this file, or in numba's per-user cache where that is read-only), so a state costs one pass over the
operators its atoms reach, not one Python step per atom. At 100 blocks (20,200 operators) that is about 0.8 ms
a state against 4.7 ms for the numpy loop a cost level at a time that this replaced, and 10-40 ms in Python.

They compute what :class:`~gideon_cd.planners.relaxed.RelaxedTask` computes in Python, step for step: the same
order of atoms, the same achiever on ties, the same place to stop, so a task's h_FF, helpful actions and
relaxed plan do not depend on which of the two computed them. Nothing here keeps scratch between calls.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _push(head: np.ndarray, entry_atom: np.ndarray, entry_next: np.ndarray, entries: int, atom: int, cost: int) -> int:
    """Put ``atom`` in the bucket of ``cost`` as entry ``entries``; the next free entry."""
    entry_atom[entries] = atom
    entry_next[entries] = head[cost]
    head[cost] = entries
    return entries + 1


@njit(cache=True)
def _bucket(head: np.ndarray, entry_atom: np.ndarray, entry_next: np.ndarray, c: int) -> np.ndarray:
    """The atoms of the bucket of cost ``c``, sorted (the order ``RelaxedTask`` reads a bucket in)."""
    n, current = 0, head[c]
    while current >= 0:
        n, current = n + 1, entry_next[current]
    atoms, current = np.empty(n, dtype=np.int64), head[c]
    for i in range(n):
        atoms[i], current = entry_atom[current], entry_next[current]
    return np.sort(atoms)


@njit(cache=True)
def _offer(  # noqa: PLR0913 (compiled: arrays one by one)
    o: int,
    new_cost: int,
    adds: tuple[np.ndarray, np.ndarray],
    cost: np.ndarray,
    achiever: np.ndarray,
    is_goal: np.ndarray,
    unreached: int,
    buckets: tuple[np.ndarray, np.ndarray, np.ndarray],
    entries: int,
) -> tuple[int, int]:
    """Let operator ``o``, applicable at ``new_cost`` (below the buckets' end), lower the costs of what it adds;
    each atom lowered goes into the bucket of ``new_cost``. The next free entry, and how many goals got a cost."""
    add_ptr, add_idx = adds
    reached = 0
    for f in range(add_ptr[o], add_ptr[o + 1]):
        q = add_idx[f]
        if new_cost < cost[q]:
            reached += is_goal[q] and cost[q] == unreached
            cost[q], achiever[q] = new_cost, o
            entries = _push(buckets[0], buckets[1], buckets[2], entries, q, new_cost)
    return entries, reached


@njit(cache=True)
def h_add(  # noqa: PLR0913 (a compiled kernel takes the grounding's arrays one by one)
    levels: int,
    state_ids: np.ndarray,
    n_atoms: int,
    pre: tuple[np.ndarray, np.ndarray, np.ndarray],
    adds: tuple[np.ndarray, np.ndarray],
    no_pre: np.ndarray,
    is_goal: np.ndarray,
    unreached: int,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Each atom's h_add cost (``unreached``: none) and achiever (-1: none), as ``RelaxedTask._h_add`` computes
    them, and ``False`` (unfinished) where a cost reached ``levels``, for the caller to ask again with more.
    ``pre``: each operator's precondition count, and per atom the operators needing it (CSR); ``adds``: each
    operator's adds (CSR).

    A bucket (a linked list) per integer cost, read in order, each sorted by atom; an operator's cost is one more
    than the sum of its preconditions', so it never lands in the bucket being read. An atom keeps the first
    operator that offers it less than it has. It stops once every goal has a cost.
    """
    pre_count, pre_ptr, pre_idx = pre
    cost, achiever = np.full(n_atoms, unreached, dtype=np.int64), np.full(n_atoms, -1, dtype=np.int64)
    remaining, total = pre_count.copy(), np.zeros(pre_count.shape[0], dtype=np.int64)
    capacity = state_ids.shape[0] + adds[1].shape[0] + 1
    buckets = (np.full(levels, -1, dtype=np.int64), np.empty(capacity, dtype=np.int64), np.empty(capacity, dtype=np.int64))  # fmt: skip # noqa: E501
    entries = 0
    for i in state_ids:
        if cost[i]:
            cost[i] = 0
            entries = _push(buckets[0], buckets[1], buckets[2], entries, i, 0)
    if levels < 2:
        return cost, achiever, False
    for o in no_pre:
        entries, _ = _offer(o, 1, adds, cost, achiever, is_goal, unreached, buckets, entries)
    open_goals = np.sum(is_goal & (cost == unreached))
    c, top = 0, 1
    while open_goals and c <= top:
        for p in _bucket(buckets[0], buckets[1], buckets[2], c):
            if cost[p] != c:  # lowered to a cheaper bucket since it was put here
                continue
            for e in range(pre_ptr[p], pre_ptr[p + 1]):
                o = pre_idx[e]
                remaining[o] -= 1
                if remaining[o]:
                    total[o] += c
                elif total[o] + c + 1 >= levels:  # every precondition reached, at a cost past the buckets
                    return cost, achiever, False
                else:  # every precondition reached: the operator applies
                    entries, reached = _offer(o, total[o] + c + 1, adds, cost, achiever, is_goal, unreached, buckets, entries)  # fmt: skip # noqa: E501
                    open_goals -= reached
                    top = max(top, total[o] + c + 1)
            if not open_goals:
                break
        c += 1
    return cost, achiever, True


@njit(cache=True)
def relaxed_plan(  # noqa: PLR0913 (compiled: arrays one by one)
    cost: np.ndarray,
    achiever: np.ndarray,
    goals: np.ndarray,
    op_pre_ptr: np.ndarray,
    op_pre_idx: np.ndarray,
    op_action: np.ndarray,
    n_actions: int,
) -> tuple[int, np.ndarray, np.ndarray]:
    """From :func:`h_add`'s costs and achievers (every goal reached): the number of distinct actions of the relaxed
    plan (h_FF), its operators, and the sorted action indices of those of its operators whose preconditions all
    hold in the state (cost 0), one per operator. The plan goes back from the goals through each atom's achiever,
    as ``RelaxedTask._relaxed_plan``."""
    n_atoms, n_ops = cost.shape[0], op_action.shape[0]
    marked = np.zeros(n_atoms, dtype=np.bool_)
    chosen_flag, action_flag = np.zeros(n_ops, dtype=np.bool_), np.zeros(n_actions, dtype=np.bool_)
    stack = np.empty(goals.shape[0] + op_pre_idx.shape[0] + 1, dtype=np.int64)
    chosen, helpful = np.empty(n_ops, dtype=np.int64), np.empty(n_ops, dtype=np.int64)
    depth, n_chosen, n_helpful, h = 0, 0, 0, 0
    for g in goals:
        if cost[g] > 0:
            stack[depth] = g
            depth += 1
    while depth:
        depth -= 1
        p = stack[depth]
        if marked[p]:
            continue
        marked[p] = True
        o = achiever[p]
        if o < 0 or chosen_flag[o]:
            continue
        chosen_flag[o], chosen[n_chosen] = True, o
        n_chosen += 1
        a = op_action[o]
        h += not action_flag[a]
        action_flag[a] = True
        applies = True
        for e in range(op_pre_ptr[o], op_pre_ptr[o + 1]):
            q = op_pre_idx[e]
            if cost[q] > 0:
                applies = False
                if not marked[q]:
                    stack[depth] = q
                    depth += 1
        if applies:
            helpful[n_helpful] = a
            n_helpful += 1
    return h, chosen[:n_chosen].copy(), np.sort(helpful[:n_helpful])


@njit(cache=True)
def broken_counts(  # noqa: PLR0913 (compiled: arrays one by one)
    chosen: np.ndarray,
    add_ptr: np.ndarray,
    add_idx: np.ndarray,
    op_pre_ptr: np.ndarray,
    op_pre_idx: np.ndarray,
    op_action: np.ndarray,
    is_goal: np.ndarray,
    own: np.ndarray,
    delete_ptr: np.ndarray,
    delete_idx: np.ndarray,
) -> np.ndarray:
    """Per action ``own[i]`` (deleting the atoms of CSR row ``i``): how many of its deletes the relaxed plan
    (``chosen``: its operators) still needs, a goal or another action's precondition, and does not add back
    (:meth:`GroundedSuccessors.ranks <gideon_cd.planners.grounded.GroundedSuccessors.ranks>`)."""
    n_atoms = is_goal.shape[0]
    made = np.zeros(n_atoms, dtype=np.bool_)
    first_user = np.full(n_atoms, -1, dtype=np.int64)  # an action of the plan needing the atom
    shared = np.zeros(n_atoms, dtype=np.bool_)  # two or more of its actions need it
    for o in chosen:
        for f in range(add_ptr[o], add_ptr[o + 1]):
            made[add_idx[f]] = True
        a = op_action[o]
        for e in range(op_pre_ptr[o], op_pre_ptr[o + 1]):
            q = op_pre_idx[e]
            if first_user[q] < 0:
                first_user[q] = a
            elif first_user[q] != a:
                shared[q] = True
    counts = np.zeros(own.shape[0], dtype=np.int64)
    for i in range(own.shape[0]):
        for e in range(delete_ptr[i], delete_ptr[i + 1]):
            d = delete_idx[e]
            if not made[d] and (is_goal[d] or shared[d] or (first_user[d] >= 0 and first_user[d] != own[i])):
                counts[i] += 1
    return counts
