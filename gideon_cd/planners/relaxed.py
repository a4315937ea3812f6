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
import itertools
from collections import OrderedDict
from collections.abc import Iterable

from gideon_cd.pddl.logic import TRUE, And, Atom, Equals, Formula, GroundAction, GroundAtom, Not
from gideon_cd.pddl.query import Query
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.state import State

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


def _saturated(task, schema, group, reach: set[GroundAtom]) -> bool:
    """Whether every type-correct grounding of every add of ``group`` is already in ``reach``."""
    types = dict(schema.parameters) | dict(group.variables)
    for atom in group.adds:
        pattern = [task.objects_of(types[a]) if a in types else (a,) for a in atom.args]
        size = 1
        for objs in pattern:
            size *= len(objs)
        if size > 100_000:
            return False
        sets = [frozenset(objs) for objs in pattern]
        have = sum(
            1 for fact in reach if fact[0] == atom.predicate and all(v in allowed for v, allowed in zip(fact[1:], sets))
        )
        if have < size or len(set(atom.args)) < len(atom.args):
            return False
    return True


class Grounding:
    """Reachable ground actions as relaxed operators over integer atom ids (see the module docstring)."""

    def __init__(self, sim: Simulator, conditional: str, seed: frozenset[GroundAtom]) -> None:
        if conditional not in ("needed", "all", "none"):
            raise ValueError("conditional must be 'needed', 'all' or 'none'")
        task = sim.task
        static = task.static_predicates
        schemas = [(s, relax(s.precondition)) for s in task.actions]
        pre_queries = {s.name: Query(sim, s.parameters, pre) for s, pre in schemas}
        eff_queries = {
            s.name: [(Query(sim, g.variables, relax(g.condition)), relax(g.condition), g) for g in s.effects]
            for s in task.actions
        }
        reach: set[GroundAtom] = set(seed)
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
            # In "needed" mode a conditional effect whose every add is already reached in all
            # its type-correct groundings cannot matter: skip grounding it (often most of the work).
            skip = {
                (schema.name, k)
                for schema in task.actions
                for k, group in enumerate(schema.effects)
                if conditional != "all" and _saturated(task, schema, group, reach)
            }
            for action, (_, _, conds, b) in grounded.items():
                conds.clear()
                for k, (query, cond, group) in enumerate(eff_queries[action.name]):
                    if not group.adds or (not group.variables and cond == TRUE) or (action.name, k) in skip:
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


_SUPERSET_LIMIT = 20_000


def _seed_atoms(task) -> tuple[frozenset[GroundAtom], bool]:
    """Where grounding starts: static facts plus every type-correct fluent atom when there are few.

    Starting from that superset makes the grounding independent of the initial
    state (so problems that share objects and static facts share it) and reaches
    its fixpoint in one round; unreachable operators it adds never fire in h_add.
    With too many fluent atoms, the initial state itself is used.
    """
    static = task.static_predicates
    fluent = [(name, types) for name, types in task.predicates.items() if name not in static]
    total = 0
    for _, types in fluent:
        size = 1
        for t in types:
            size *= len(task.objects_of(t))
        total += size
    if total > _SUPERSET_LIMIT:
        return frozenset(task.init), False
    atoms = {a for a in task.init if a[0] in static}
    for name, types in fluent:
        atoms.update((name, *args) for args in itertools.product(*(task.objects_of(t) for t in types)))
    return frozenset(atoms), True


_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 8


def grounding_for(sim: Simulator, conditional: str = "needed") -> Grounding:
    """The :class:`Grounding` of ``sim``'s task, shared with earlier tasks of the same domain, objects and statics."""
    task = sim.task
    seed, shared = _seed_atoms(task)
    key = (task.domain_text, tuple(sorted(task.objects.items())), seed if shared else frozenset(task.init), conditional)
    found = _CACHE.get(key)
    if found is not None:
        _CACHE.move_to_end(key)
        return found
    grounding = Grounding(sim, conditional, seed)
    _CACHE[key] = grounding
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return grounding


class RelaxedTask:
    """The delete relaxation of one task (a shared :class:`Grounding` plus its goal) and h_FF."""

    def __init__(self, sim: Simulator, conditional: str = "needed") -> None:
        g = grounding_for(sim, conditional)
        self.grounding = g
        self.atoms, self.atom_id, self.actions, self.ops = g.atoms, g.atom_id, g.actions, g.ops
        self.pre_of, self.no_pre_ops = g.pre_of, g.no_pre_ops
        aid = self.atom_id
        goal = positive_atoms(relax(sim.task.goal), {})
        self.goal_unreachable = any(a not in g.reachable for a in goal)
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
