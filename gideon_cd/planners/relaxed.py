"""Delete relaxation of a task: grounded on the fly over reachable atoms, with h_add / h_FF.

Grounding: every schema's precondition is relaxed (positive atoms and
(in)equalities kept, everything else assumed true, which over-approximates) and
joined, with the simulator's own query engine, against the atoms reachable so
far, until no new atom appears. Only reachable ground actions are ever built.

Each ground action becomes one relaxed operator (fluent preconditions -> its
unconditional adds); a conditional effect becomes an extra operator with the
effect condition added to the preconditions. Conditional effects whose adds some
unconditional operator also achieves are left out by default
(``conditional="needed"``): they multiply the operator count (a ``forall`` over
joints and angles) without changing which atoms are reachable, and the search
runs on the real simulator anyway.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable

from ..logic import TRUE, And, Atom, Equals, Formula, GroundAtom, Not
from ..simulator import GroundAction, Simulator, State, _Query

INF = float("inf")


def relax(formula: Formula) -> Formula:
    """``formula`` with every part that is not a positive atom or an (in)equality replaced by true."""
    if isinstance(formula, (Atom, Equals)):
        return formula
    if isinstance(formula, Not) and isinstance(formula.arg, Equals):
        return formula
    if isinstance(formula, And):
        return And(tuple(relax(p) for p in formula.parts))
    return TRUE


def positive_atoms(formula: Formula, binding) -> list[GroundAtom]:
    """Ground positive atoms of the relaxed ``formula`` under ``binding``."""
    if isinstance(formula, Atom):
        return [formula.ground(binding)]
    if isinstance(formula, And):
        return [a for p in formula.parts for a in positive_atoms(p, binding)]
    return []


class RelaxedTask:
    """The grounded delete relaxation of a task and its heuristics."""

    def __init__(self, sim: Simulator, conditional: str = "needed") -> None:
        if conditional not in ("needed", "all", "none"):
            raise ValueError("conditional must be 'needed', 'all' or 'none'")
        self.sim = sim
        task = sim.task
        static = task.static_predicates
        schemas = [(s, relax(s.precondition)) for s in task.actions]
        pre_queries = {s.name: _Query(sim, s.parameters, pre) for s, pre in schemas}
        eff_queries = {
            s.name: [(_Query(sim, g.variables, relax(g.condition)), relax(g.condition), g) for g in s.effects]
            for s in task.actions
        }
        reach: set[GroundAtom] = set(task.init)
        # ground action -> (preconditions, unconditional adds, [(condition atoms, adds)])
        grounded: dict[GroundAction, tuple[list, set, list, dict]] = {}
        # Alternate two fixpoints: preconditions with unconditional adds (cheap, many
        # rounds), then one pass over the conditional effects; stop when neither adds.
        while True:
            while True:
                state = State(reach)
                new_atoms: set[GroundAtom] = set()
                for schema, pre in schemas:
                    names = schema.parameter_names
                    for b in pre_queries[schema.name].solutions(state, {}):
                        action = GroundAction(schema.name, tuple(b[n] for n in names))
                        if action in grounded:
                            continue
                        uncond: set[GroundAtom] = set()
                        for _, cond, group in eff_queries[schema.name]:
                            if not group.variables and cond == TRUE:
                                uncond.update(a.ground(b) for a in group.adds)
                        grounded[action] = (positive_atoms(pre, b), uncond, [], b)
                        new_atoms.update(a for a in uncond if a not in reach)
                if not new_atoms:
                    break
                reach |= new_atoms
            state = State(reach)
            new_atoms = set()
            for action, (_, _, conds, b) in grounded.items():
                conds.clear()
                for query, cond, group in eff_queries[action.name]:
                    if not group.adds or (not group.variables and cond == TRUE):
                        continue
                    for eb in query.solutions(state, b):
                        adds = [a.ground(eb) for a in group.adds]
                        conds.append((positive_atoms(cond, eb), adds))
                        new_atoms.update(a for a in adds if a not in reach)
            if not new_atoms:
                break
            reach |= new_atoms
        self.reachable = frozenset(reach)
        fluent = sorted(a for a in reach if a[0] not in static)
        self.atom_id = {a: i for i, a in enumerate(fluent)}
        self.atoms = fluent
        unconditional_adds = {a for _, uncond, _, _ in grounded.values() for a in uncond}
        self.actions: list[GroundAction] = sorted(grounded)
        ops: list[tuple[tuple[int, ...], tuple[int, ...], int]] = []
        aid = self.atom_id
        for index, action in enumerate(self.actions):
            pre, uncond, conds, _ = grounded[action]
            pre_ids = tuple(sorted({aid[a] for a in pre if a in aid}))
            if uncond:
                ops.append((pre_ids, tuple(sorted(aid[a] for a in uncond if a in aid)), index))
            for catoms, adds in conds:
                if conditional == "none" or (conditional == "needed" and set(adds) <= unconditional_adds):
                    continue
                cpre = tuple(sorted(set(pre_ids) | {aid[a] for a in catoms if a in aid}))
                ops.append((cpre, tuple(sorted(aid[a] for a in adds if a in aid)), index))
        self.ops = ops
        self.pre_of: list[list[int]] = [[] for _ in fluent]
        for o, (pre, _, _) in enumerate(ops):
            for p in pre:
                self.pre_of[p].append(o)
        self.no_pre_ops = [o for o, (pre, _, _) in enumerate(ops) if not pre]
        goal = positive_atoms(relax(task.goal), {})
        self.goal_unreachable = any(a not in reach for a in goal)
        self.goal_ids = sorted({aid[a] for a in goal if a in aid})

    def evaluate(self, state: Iterable[GroundAtom]) -> tuple[float, list[GroundAction]]:
        """h_FF of ``state`` (size of a relaxed plan; inf on a dead end) and its helpful actions.

        Costs come from h_add (a Dijkstra over atoms); the relaxed plan is read
        back through each atom's cheapest achiever. Helpful actions are the relaxed
        plan's actions whose relaxed preconditions hold in ``state``.
        """
        if self.goal_unreachable:
            return INF, []
        aid = self.atom_id
        ops = self.ops
        n = len(self.atoms)
        cost = [INF] * n
        achiever = [-1] * n
        remaining = [len(pre) for pre, _, _ in ops]
        total = [0.0] * len(ops)
        heap: list[tuple[float, int]] = []
        for atom in state:
            i = aid.get(atom)
            if i is not None:
                cost[i] = 0.0
                heap.append((0.0, i))
        heapq.heapify(heap)
        for o in self.no_pre_ops:
            for q in ops[o][1]:
                if 1.0 < cost[q]:
                    cost[q], achiever[q] = 1.0, o
                    heapq.heappush(heap, (1.0, q))
        goals = self.goal_ids
        open_goals = sum(1 for g in goals if cost[g] == INF)
        done = [False] * n
        pre_of = self.pre_of
        while heap and open_goals:
            c, p = heapq.heappop(heap)
            if done[p] or c > cost[p]:
                continue
            done[p] = True
            for o in pre_of[p]:
                total[o] += c
                remaining[o] -= 1
                if remaining[o] == 0:
                    new = total[o] + 1.0
                    for q in ops[o][1]:
                        if new < cost[q]:
                            if cost[q] == INF and q in goals:
                                open_goals -= 1
                            cost[q], achiever[q] = new, o
                            heapq.heappush(heap, (new, q))
            # a goal reached at zero cost is counted at initialisation
        if any(cost[g] == INF for g in goals):
            return INF, []
        # relaxed plan extraction
        chosen: set[int] = set()
        marked = [False] * n
        stack = [g for g in goals if cost[g] > 0]
        while stack:
            p = stack.pop()
            if marked[p]:
                continue
            marked[p] = True
            o = achiever[p]
            if o < 0:
                continue
            chosen.add(o)
            stack.extend(q for q in ops[o][0] if cost[q] > 0 and not marked[q])
        actions = {ops[o][2] for o in chosen}
        helpful = sorted(self.actions[ops[o][2]] for o in chosen if all(cost[q] == 0 for q in ops[o][0]))
        return float(len(actions)), helpful
