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
from dataclasses import dataclass
from typing import NamedTuple

from gideon_cd.pddl.logic import TRUE, And, Atom, EffectGroup, Equals, Formula, GroundAction, GroundAtom, Not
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


class RelaxedOperator(NamedTuple):
    """A relaxed operator over atom ids: when every ``pre`` holds, its ``adds`` do; ``action`` indexes
    :attr:`Grounding.actions` (one ground action may give several operators, one per conditional effect)."""

    pre: tuple[int, ...]
    adds: tuple[int, ...]
    action: int


class ConditionalAdd(NamedTuple):
    """A ground conditional effect: its (relaxed) condition atoms and the atoms it adds."""

    condition: list[GroundAtom]
    adds: list[GroundAtom]


@dataclass
class GroundedAction:
    """One reachable ground action: its relaxed precondition atoms, what it adds, and its binding."""

    preconditions: list[GroundAtom]
    unconditional_adds: set[GroundAtom]
    conditional: list[ConditionalAdd]
    binding: dict[str, str]


class _EffectQuery(NamedTuple):
    """An effect group with its relaxed condition and the query binding its variables."""

    query: Query
    condition: Formula  # relaxed
    group: EffectGroup

    @classmethod
    def of(cls, sim: Simulator, group: EffectGroup) -> _EffectQuery:
        condition = relax(group.condition)
        return cls(Query(sim, group.variables, condition), condition, group)

    @property
    def unconditional(self) -> bool:
        return not self.group.variables and self.condition == TRUE


class _Grounder:
    """The reachability fixpoint behind a :class:`Grounding` (thrown away once it is reached)."""

    def __init__(self, sim: Simulator, conditional: str) -> None:
        task = sim.task
        self.task = task
        self.conditional = conditional
        self.schemas = [(s, relax(s.precondition)) for s in task.actions]
        self.preconditions = {s.name: Query(sim, s.parameters, pre) for s, pre in self.schemas}
        self.effects = {s.name: [_EffectQuery.of(sim, g) for g in s.effects] for s in task.actions}
        self.grounded: dict[GroundAction, GroundedAction] = {}

    def run(self, seed: frozenset[GroundAtom]) -> set[GroundAtom]:
        """Alternate two fixpoints until neither adds an atom: preconditions with unconditional adds
        (cheap, many rounds), then one pass over the conditional effects. Returns the reachable atoms."""
        reach: set[GroundAtom] = set(seed)
        while True:
            self._close_unconditional(reach)
            new_atoms = self._conditional_pass(reach)
            if not new_atoms:
                return reach
            reach |= new_atoms

    def _close_unconditional(self, reach: set[GroundAtom]) -> None:
        while True:
            state = State(reach)
            new_atoms: set[GroundAtom] = set()
            for schema, pre in self.schemas:
                names = schema.parameter_names
                for b in self.preconditions[schema.name].solutions(state, {}):
                    action = GroundAction(schema.name, tuple(b[n] for n in names))
                    if action in self.grounded:
                        continue
                    uncond = {a.ground(b) for e in self.effects[schema.name] if e.unconditional for a in e.group.adds}
                    self.grounded[action] = GroundedAction(positive_atoms(pre, b), uncond, [], b)
                    new_atoms.update(a for a in uncond if a not in reach)
            if not new_atoms:
                return
            reach |= new_atoms

    def _conditional_pass(self, reach: set[GroundAtom]) -> set[GroundAtom]:
        """Ground every action's conditional effects in ``reach``; the atoms they add that are new."""
        state = State(reach)
        new_atoms: set[GroundAtom] = set()
        # In "needed" mode a conditional effect whose every add is already reached in all
        # its type-correct groundings cannot matter: skip grounding it (often most of the work).
        skip = {
            (schema.name, k)
            for schema in self.task.actions
            for k, group in enumerate(schema.effects)
            if self.conditional != "all" and _saturated(self.task, schema, group, reach)
        }
        for action, ground in self.grounded.items():
            ground.conditional.clear()
            for k, effect in enumerate(self.effects[action.name]):
                if not effect.group.adds or effect.unconditional or (action.name, k) in skip:
                    continue
                for eb in effect.query.solutions(state, ground.binding):
                    adds = [a.ground(eb) for a in effect.group.adds]
                    ground.conditional.append(ConditionalAdd(positive_atoms(effect.condition, eb), adds))
                    new_atoms.update(a for a in adds if a not in reach)
        return new_atoms


class Grounding:
    """Reachable ground actions as relaxed operators over integer atom ids (see the module docstring)."""

    def __init__(self, sim: Simulator, conditional: str, seed: frozenset[GroundAtom]) -> None:
        if conditional not in ("needed", "all", "none"):
            raise ValueError("conditional must be 'needed', 'all' or 'none'")
        grounder = _Grounder(sim, conditional)
        reach = grounder.run(seed)
        self.reachable = frozenset(reach)
        static = sim.task.static_predicates
        self.atoms: list[GroundAtom] = sorted(a for a in reach if a[0] not in static)
        self.atom_id = {a: i for i, a in enumerate(self.atoms)}
        self.actions: list[GroundAction] = sorted(grounder.grounded)
        self.ops = self._operators(grounder.grounded, conditional)
        self.pre_of: list[list[int]] = [[] for _ in self.atoms]
        for o, op in enumerate(self.ops):
            for p in op.pre:
                self.pre_of[p].append(o)
        self.no_pre_ops = [o for o, op in enumerate(self.ops) if not op.pre]
        # the same operators as flat columns, for the inner loops of h_add (index access is the fast one)
        self.op_adds: list[tuple[int, ...]] = [op.adds for op in self.ops]
        self.op_pre_count: list[int] = [len(op.pre) for op in self.ops]

    def _operators(self, grounded: dict[GroundAction, GroundedAction], conditional: str) -> list[RelaxedOperator]:
        unconditional_adds = {a for g in grounded.values() for a in g.unconditional_adds}
        aid = self.atom_id

        def ids(atoms: Iterable[GroundAtom]) -> set[int]:
            return {aid[a] for a in atoms if a in aid}

        ops: list[RelaxedOperator] = []
        for index, action in enumerate(self.actions):
            ground = grounded[action]
            pre = ids(ground.preconditions)
            if ground.unconditional_adds:
                ops.append(RelaxedOperator(tuple(sorted(pre)), tuple(sorted(ids(ground.unconditional_adds))), index))
            for effect in ground.conditional:
                if conditional == "none" or (conditional == "needed" and set(effect.adds) <= unconditional_adds):
                    continue
                adds = tuple(sorted(aid[a] for a in effect.adds if a in aid))
                ops.append(RelaxedOperator(tuple(sorted(pre | ids(effect.condition))), adds, index))
        return ops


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
        self.atoms, self.atom_id, self.actions, self.ops = g.atoms, g.atom_id, g.actions, g.ops
        self.pre_of, self.no_pre_ops = g.pre_of, g.no_pre_ops
        self.op_adds, self.op_pre_count = g.op_adds, g.op_pre_count
        aid = self.atom_id
        goal = positive_atoms(relax(sim.task.goal), {})
        self.goal_unreachable = any(a not in g.reachable for a in goal)
        self.goal_ids = sorted({aid[a] for a in goal if a in aid})
        self._reach_of_init: list[bool] | None = None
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
        while stack:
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
        if self.goal_unreachable:
            return INF, []
        cost, achiever = self._h_add(state)
        if any(cost[g] == INF for g in self.goal_ids):
            return INF, []
        chosen = self._relaxed_plan(cost, achiever)
        ops = self.ops
        actions = {ops[o].action for o in chosen}
        helpful = sorted(self.actions[ops[o].action] for o in chosen if all(cost[q] == 0 for q in ops[o].pre))
        return float(len(actions)), helpful

    def _h_add(self, state: Iterable[GroundAtom]) -> tuple[list[float], list[int]]:
        """Each atom's h_add cost from ``state`` and the operator achieving it cheapest (-1: none),
        computed until every goal has its cost."""
        adds = self.op_adds
        cost, achiever, heap = self._initial_costs(state)
        pre_of = self._pre_of_for(heap)
        remaining = self.op_pre_count.copy()
        total = [0.0] * len(remaining)
        goals = self.goal_ids
        open_goals = sum(1 for g in goals if cost[g] == INF)  # a goal reached at zero cost is counted here
        done = [False] * len(cost)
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
                    for q in adds[o]:
                        if new < cost[q]:
                            if cost[q] == INF and q in goals:
                                open_goals -= 1
                            cost[q], achiever[q] = new, o
                            heapq.heappush(heap, (new, q))
        return cost, achiever

    def _pre_of_for(self, heap: list[tuple[float, int]]) -> list[list[int]]:
        """The trimmed operator lists when every atom of the state (cost 0 in ``heap``) is one the
        initial state reaches, else all of them (a state given from elsewhere may reach more)."""
        reach = self._reach_of_init
        if reach is None or not all(reach[i] for c, i in heap if c == 0.0):
            return self.pre_of
        return self._live_pre_of

    def _initial_costs(self, state: Iterable[GroundAtom]) -> tuple[list[float], list[int], list[tuple[float, int]]]:
        """Costs 0 for the atoms of ``state`` and 1 for what operators without preconditions add; the heap."""
        aid, adds = self.atom_id, self.op_adds
        cost = [INF] * len(self.atoms)
        achiever = [-1] * len(self.atoms)
        heap: list[tuple[float, int]] = []
        for atom in state:
            i = aid.get(atom)
            if i is not None:
                cost[i] = 0.0
                heap.append((0.0, i))
        heapq.heapify(heap)
        for o in self.no_pre_ops:
            for q in adds[o]:
                if 1.0 < cost[q]:
                    cost[q], achiever[q] = 1.0, o
                    heapq.heappush(heap, (1.0, q))
        return cost, achiever, heap

    def _relaxed_plan(self, cost: list[float], achiever: list[int]) -> set[int]:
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
