"""The compiled inner loops of :mod:`gideon_cd.planners.array_ff`: h_add to every goal, the relaxed plan, and
the helpful actions' ranks.

All are plain loops over the grounding's CSR arrays, compiled by numba on first use (and cached on disk
beside this file, or in numba's per-user cache where that is read-only), so a state costs one pass over the
operators its atoms reach, not one Python step per atom or one numpy call per cost level. At 100 blocks
(20,200 operators) that is 0.5 ms a state against 4.7 ms for the level-by-level numpy loop this replaced.

Nothing here allocates scratch that outlives a call, so calls from several threads do not share state.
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
def _offer(  # noqa: PLR0913 (compiled: arrays one by one)
    o: int,
    new_cost: int,
    width: np.int64,
    add_ptr: np.ndarray,
    add_idx: np.ndarray,
    key: np.ndarray,
    cost: np.ndarray,
    buckets: tuple[np.ndarray, np.ndarray, np.ndarray],
    entries: int,
) -> int:
    """Let operator ``o``, applicable at ``new_cost``, lower the keys of what it adds, each atom lowered into the
    bucket of ``new_cost``; the next free entry, or -1 where ``new_cost`` is past the buckets."""
    head, entry_atom, entry_next = buckets
    offered = new_cost * width + o
    for f in range(add_ptr[o], add_ptr[o + 1]):
        q = add_idx[f]
        if offered < key[q]:
            if new_cost >= head.shape[0]:
                return -1
            key[q], cost[q] = offered, new_cost
            entries = _push(head, entry_atom, entry_next, entries, q, new_cost)
    return entries


@njit(cache=True)
def h_add_keys(  # noqa: PLR0913 (a compiled kernel takes the grounding's arrays one by one)
    levels: int,
    state_ids: np.ndarray,
    n_atoms: int,
    pre: tuple[np.ndarray, np.ndarray, np.ndarray],
    adds: tuple[np.ndarray, np.ndarray],
    no_pre: np.ndarray,
    is_goal: np.ndarray,
    width: np.int64,
    unreached: np.int64,
) -> tuple[np.ndarray, bool]:
    """Per atom its h_add cost times ``width`` plus its achiever (0 for the state's atoms, ``unreached`` where not
    reached), final up to the costliest goal (``is_goal``: per atom, whether the goal names it); ``False``
    (unfinished) where a cost reached ``levels``. ``pre``: each operator's precondition count, and per atom the
    operators needing it (CSR); ``adds``: each operator's adds.

    A Dijkstra with a bucket (a linked list) per integer cost: an operator costs more than each of its
    preconditions, so it never lands in the bucket being read, whose keys are final. Each operator fires once.
    """
    (pre_count, pre_ptr, pre_idx), (add_ptr, add_idx) = pre, adds
    key = np.full(n_atoms, unreached, dtype=np.int64)
    cost = np.full(n_atoms, -1, dtype=np.int64)
    settled = np.zeros(n_atoms, dtype=np.bool_)
    open_goals = int(is_goal.sum())
    remaining, total = pre_count.copy(), np.zeros(pre_count.shape[0], dtype=np.int64)
    capacity = state_ids.shape[0] + add_idx.shape[0] + 1
    buckets = (
        np.full(levels, -1, dtype=np.int64),
        np.empty(capacity, dtype=np.int64),
        np.empty(capacity, dtype=np.int64),
    )
    entries = 0
    for i in state_ids:
        key[i], cost[i] = 0, 0
        entries = _push(buckets[0], buckets[1], buckets[2], entries, i, 0)
    for o in no_pre:
        entries = _offer(o, 1, width, add_ptr, add_idx, key, cost, buckets, entries)
        if entries < 0:
            return key, False
    c = 0
    while open_goals > 0 and c < levels:
        current = buckets[0][c]
        while current >= 0:
            p = buckets[1][current]
            current = buckets[2][current]
            if settled[p] or cost[p] != c:  # settled already, or lowered to a cheaper bucket since
                continue
            settled[p] = True
            open_goals -= is_goal[p]
            for e in range(pre_ptr[p], pre_ptr[p + 1]):
                o = pre_idx[e]
                remaining[o] -= 1
                total[o] += c
                if not remaining[o]:  # every precondition settled: the operator applies
                    entries = _offer(o, total[o] + 1, width, add_ptr, add_idx, key, cost, buckets, entries)
                    if entries < 0:
                        return key, False
        c += 1
    return key, True


@njit(cache=True)
def relaxed_plan(
    key: np.ndarray,
    width: np.int64,
    goals: np.ndarray,
    op_pre_ptr: np.ndarray,
    op_pre_idx: np.ndarray,
    op_action: np.ndarray,
    n_actions: int,
) -> tuple[int, np.ndarray, np.ndarray]:
    """From :func:`h_add_keys`' keys (every goal reached): the number of distinct actions of the relaxed plan
    (h_FF), its operators, and the action indices of those of its operators whose preconditions all hold
    in the state (cost 0), one per operator, unsorted (numba's sort takes seconds to compile). The plan goes back
    from the goals through each atom's achiever."""
    n_atoms, n_ops = key.shape[0], op_action.shape[0]
    marked = np.zeros(n_atoms, dtype=np.bool_)
    chosen_flag = np.zeros(n_ops, dtype=np.bool_)
    action_flag = np.zeros(n_actions, dtype=np.bool_)
    stack = np.empty(goals.shape[0] + op_pre_idx.shape[0] + 1, dtype=np.int64)
    chosen = np.empty(n_ops, dtype=np.int64)
    helpful = np.empty(n_ops, dtype=np.int64)
    depth, n_chosen, n_helpful, h = 0, 0, 0, 0
    for g in goals:
        if key[g] >= width:  # cost above 0: not in the state
            stack[depth] = g
            depth += 1
    while depth:
        depth -= 1
        p = stack[depth]
        if marked[p]:
            continue
        marked[p] = True
        o = key[p] % width
        if chosen_flag[o]:
            continue
        chosen_flag[o] = True
        chosen[n_chosen] = o
        n_chosen += 1
        a = op_action[o]
        if not action_flag[a]:
            action_flag[a] = True
            h += 1
        applies = True
        for e in range(op_pre_ptr[o], op_pre_ptr[o + 1]):
            q = op_pre_idx[e]
            if key[q] >= width:
                applies = False
                if not marked[q]:
                    stack[depth] = q
                    depth += 1
        if applies:
            helpful[n_helpful] = a
            n_helpful += 1
    return h, chosen[:n_chosen].copy(), helpful[:n_helpful].copy()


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
