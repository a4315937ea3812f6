"""Delete relaxation of a task, with h_add / h_FF, over the relaxed grounding.

The grounding (:mod:`gideon_cd.planners.grounding`) turns each ground action into
one relaxed operator (fluent preconditions -> its unconditional adds); a
conditional effect becomes an extra operator with the effect condition added to
the preconditions. Conditional effects whose adds some unconditional operator
also achieves are left out by default (``conditional="needed"``): they multiply
the operator count (a ``forall`` over joints and angles) without changing which
atoms are reachable, and the search runs on the real simulator anyway. Every
h_add evaluation checks the simulator's budget (deadline and stop event) every
:data:`~gideon_cd.pddl.budget.CHECK_EVERY` steps.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable

from gideon_cd.pddl.budget import CHECK_EVERY
from gideon_cd.pddl.logic import GroundAction, GroundAtom
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.planners.grounding import grounding_for, positive_atoms, relax

INF = float("inf")
ARRAY_MIN_OPS = 8_000
"""From this many operators on, the search (and the prompts', :mod:`gideon_cd.planners.helpful`) takes h_FF from
:mod:`gideon_cd.planners.array_ff` (compiled loops: 10x faster at 20,000 operators, but the first evaluation of a
process loads numba and the compiled code, 0.8 s), whose ties between achievers are its own; below it,
:meth:`RelaxedTask.evaluate`'s. Lowering it to 2,000 (commit f0577f4, reverted) sped up the 5x sizes but put
that 0.8 s before the first action there, and the changed ties cost the IPC childsnack p94 its plan (51
expansions became a timeout: bench/results/scale/compiled_ff/tries/notes.md)."""
UNREACHED = 1 << 62
"""The h_add cost of an atom not reached (costs are integers: the sums of unit action costs)."""


class RelaxedTask:
    """The delete relaxation of one task (a shared :class:`Grounding` plus its goal) and h_FF.

    The shared grounding starts from every type-correct atom, so it holds operators that no
    state of this problem can fire (in logistics, loading into an airplane at a place it can
    never fly to: 14,000 of 20,000 operators at three times the training size). h_add skips
    them for states within what the initial state reaches in the relaxation: no state reached
    from there can fire them, so the costs, achievers and ties are the same, for about half
    the work there. ``trim=False`` keeps every operator (the reference the trimmed lists are
    tested against).
    """

    def __init__(self, sim: Simulator, conditional: str = "needed", trim: bool = True) -> None:
        g = grounding_for(sim, conditional)
        self.grounding = g
        self.budget = sim.budget
        self.atoms, self.atom_id, self.actions, self.ops = g.atoms, g.atom_id, g.actions, g.ops
        self.pre_of, self.no_pre_ops = g.pre_of, g.no_pre_ops
        self.op_adds, self.op_pre_count = g.op_adds, g.op_pre_count
        aid = self.atom_id
        goal = positive_atoms(relax(sim.task.goal), {})
        self.goal_unreachable = any(a not in g.reachable for a in goal)
        self.goal_ids = sorted({aid[a] for a in goal if a in aid})
        self._is_goal = [False] * len(self.atoms)
        for g in self.goal_ids:
            self._is_goal[g] = True
        self._reach_of_init: list[bool] | None = None
        self._array = None  # the search's compiled h_FF (array_ff.ArrayRelaxation), built on first use
        self.task = sim.task
        self._successors = None  # the search's successors from the grounding (grounded.GroundedSuccessors), likewise
        self._live_pre_of = self.pre_of
        if trim:
            reach, live = self._reachable(sim.initial_state)
            if not all(live):  # else every state uses the full lists, unchecked
                self._reach_of_init = reach
                self._live_pre_of = [[o for o in ops if live[o]] for ops in self.pre_of]

    def _reachable(self, state: Iterable[GroundAtom]) -> tuple[list[bool], list[bool]]:
        """Which atoms the relaxation reaches from ``state``, and which operators it fires there."""
        reached = [False] * len(self.atoms)
        remaining = self.op_pre_count.copy()
        fired = [False] * len(self.ops)
        stack: list[int] = []

        def reach(ids: Iterable[int]) -> None:
            for i in ids:
                if not reached[i]:
                    reached[i] = True
                    stack.append(i)

        reach(i for i in (self.atom_id.get(a) for a in state) if i is not None)
        for o in self.no_pre_ops:
            fired[o] = True
            reach(self.op_adds[o])
        budget, countdown = self.budget, CHECK_EVERY
        while stack:
            countdown -= 1
            if not countdown:
                countdown = CHECK_EVERY
                budget.check("computing the relaxation")
            for o in self.pre_of[stack.pop()]:
                remaining[o] -= 1
                if remaining[o] == 0:
                    fired[o] = True
                    reach(self.op_adds[o])
        return reached, fired

    def evaluate(self, state: Iterable[GroundAtom]) -> tuple[float, list[GroundAction]]:
        """h_FF of ``state`` (size of a relaxed plan; inf on a dead end) and its helpful actions.

        Costs come from h_add (a Dijkstra over atoms); the relaxed plan is read
        back through each atom's cheapest achiever. Helpful actions are the relaxed
        plan's actions whose relaxed preconditions hold in ``state``.
        """
        h, helpful, _ = self.evaluate_plan(state)
        return h, helpful

    def evaluate_plan(self, state: Iterable[GroundAtom]) -> tuple[float, list[GroundAction], set[int]]:
        """:meth:`evaluate`'s h_FF and helpful actions, and the relaxed plan's operators (empty on a dead end)."""
        if self.goal_unreachable:
            return INF, [], set()
        self.budget.check("computing h_FF")  # and every CHECK_EVERY atoms while it does
        cost, achiever = self._h_add(state)
        if any(cost[g] == UNREACHED for g in self.goal_ids):
            return INF, [], set()
        chosen = self._relaxed_plan(cost, achiever)
        ops = self.ops
        actions = {ops[o].action for o in chosen}
        helpful = sorted(self.actions[ops[o].action] for o in chosen if all(cost[q] == 0 for q in ops[o].pre))
        return float(len(actions)), helpful, chosen

    def search_evaluate(self, state: Iterable[GroundAtom]) -> tuple[float, list[GroundAction], set[int]]:
        """h_FF, helpful actions and relaxed plan as the builtin search takes them: :meth:`evaluate_plan`'s on tasks
        of fewer than
        :data:`ARRAY_MIN_OPS` operators, else :class:`~gideon_cd.planners.array_ff.ArrayRelaxation`'s (the same
        h_add costs; ties between achievers may go the other way, so the h_FF value may differ by a tie)."""
        if len(self.ops) < ARRAY_MIN_OPS:
            return self.evaluate_plan(state)
        if self._array is None:
            from gideon_cd.planners.array_ff import ArrayRelaxation  # it builds on this module

            self._array = ArrayRelaxation(self)
        return self._array.evaluate(state)

    def _h_add(self, state: Iterable[GroundAtom]) -> tuple[list[int], list[int]]:
        """Each atom's h_add cost from ``state`` (:data:`UNREACHED`: none) and the operator achieving it
        cheapest (-1: none), computed until every goal has its cost.

        A Dijkstra over integer costs with a bucket per cost (an operator's cost is one more than the sum
        of its preconditions', so it never lands in the bucket being read): atoms are settled by cost,
        then by id, as a heap of (cost, atom) would, so ties go to the same achievers.
        """
        adds, is_goal = self.op_adds, self._is_goal
        cost, achiever, buckets = self._initial_costs(state)
        pre_of = self._pre_of_for(buckets[0])
        keys = sorted(buckets)  # the costs that have a bucket, a heap
        remaining = self.op_pre_count.copy()
        total = [0] * len(remaining)
        open_goals = sum(1 for g in self.goal_ids if cost[g] == UNREACHED)  # one reached at zero cost is counted
        budget, countdown = self.budget, CHECK_EVERY
        pop, push, bucket_of = heapq.heappop, heapq.heappush, buckets.get
        while keys and open_goals:
            c = pop(keys)
            bucket = buckets.pop(c)
            bucket.sort()
            next_cost = c + 1
            for p in bucket:
                if cost[p] != c:  # reached cheaper since it was put here
                    continue
                countdown -= 1
                if not countdown:
                    countdown = CHECK_EVERY
                    budget.check("computing h_FF")
                for o in pre_of[p]:
                    left = remaining[o] - 1
                    if left:
                        remaining[o] = left
                        total[o] += c
                        continue
                    new = total[o] + next_cost  # every precondition reached: the operator applies
                    for q in adds[o]:
                        was = cost[q]
                        if new < was:
                            if was == UNREACHED and is_goal[q]:
                                open_goals -= 1
                            cost[q] = new
                            achiever[q] = o
                            waiting = bucket_of(new)
                            if waiting is None:
                                buckets[new] = [q]
                                push(keys, new)
                            else:
                                waiting.append(q)
                if not open_goals:
                    break
        return cost, achiever

    def _pre_of_for(self, state_ids: list[int]) -> list[list[int]]:
        """The trimmed operator lists when every atom of the state (``state_ids``) is one the
        initial state reaches, else all of them (a state given from elsewhere may reach more)."""
        reach = self._reach_of_init
        if reach is None or not all(reach[i] for i in state_ids):
            return self.pre_of
        return self._live_pre_of

    def _initial_costs(self, state: Iterable[GroundAtom]) -> tuple[list[int], list[int], dict[int, list[int]]]:
        """Costs 0 for the atoms of ``state`` and 1 for what operators without preconditions add; the
        buckets of atoms by cost (bucket 0: the state's atoms)."""
        aid, adds = self.atom_id, self.op_adds
        cost = [UNREACHED] * len(self.atoms)
        achiever = [-1] * len(self.atoms)
        ids: list[int] = []
        for atom in state:
            i = aid.get(atom)
            if i is not None and cost[i]:
                cost[i] = 0
                ids.append(i)
        buckets = {0: ids}
        for o in self.no_pre_ops:
            for q in adds[o]:
                if 1 < cost[q]:
                    cost[q], achiever[q] = 1, o
                    buckets.setdefault(1, []).append(q)
        return cost, achiever, buckets

    def _relaxed_plan(self, cost: list[int], achiever: list[int]) -> set[int]:
        """The operators of the relaxed plan: the goals' achievers, then their preconditions' achievers."""
        ops = self.ops
        chosen: set[int] = set()
        marked = [False] * len(cost)
        stack = [g for g in self.goal_ids if cost[g] > 0]
        while stack:
            p = stack.pop()
            if marked[p]:
                continue
            marked[p] = True
            o = achiever[p]
            if o < 0:
                continue
            chosen.add(o)
            stack.extend(q for q in ops[o].pre if cost[q] > 0 and not marked[q])
        return chosen
