"""Relaxed grounding: every ground action a task can reach when deletes are ignored.

Every schema's precondition is relaxed (positive atoms and (in)equalities kept,
everything else assumed true, which over-approximates) and joined, with the
simulator's own query engine, against the atoms reachable so far, until no new
atom appears; only reachable ground actions are ever built. The fixpoint is
semi-naive: after the first round, a round joins only bindings that use an atom
new in the round before (each precondition atom in turn taken from those new
atoms, the rest from all reached), so no round enumerates again what an earlier
one found (blocksworld at 200 blocks: 26 s before, 4 s after; see
``bench/results/core_speed/``).

Bounded by the request (the simulator's :class:`~gideon_cd.pddl.budget.Budget`): a
task whose ground actions could exceed ``max_grounding`` is refused before any is
built (:func:`grounding_bound`, a :class:`~gideon_cd.errors.LimitError`), and the
grounding checks the deadline and the stop event every
:data:`~gideon_cd.pddl.budget.CHECK_EVERY` steps. Groundings are kept for later
tasks in a cache bounded by their estimated bytes (:data:`GROUNDING_CACHE_BYTES`).
:mod:`gideon_cd.planners.relaxed` builds h_add and h_FF on them.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import NamedTuple

from gideon_cd.errors import LimitError
from gideon_cd.pddl.budget import CHECK_EVERY, Budget
from gideon_cd.pddl.logic import (
    TRUE,
    And,
    Atom,
    EffectGroup,
    Equals,
    Formula,
    GroundAction,
    GroundAtom,
    Not,
    conjuncts,
)
from gideon_cd.pddl.query import Query
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.sized_cache import MIB, SizedCache
from gideon_cd.pddl.state import GrowingAtoms, State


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


class _DeltaJoin(NamedTuple):
    """A schema's relaxed precondition split at one positive atom: ``atom`` is matched against the atoms new
    in a round, ``rest`` (a query over the parameters ``atom`` leaves unbound) against everything reached."""

    atom: Atom
    types: tuple[frozenset[str] | None, ...]  # per argument of ``atom``: its variable's objects (None: a constant)
    rest: Query

    def bindings(self, fact: GroundAtom) -> dict[str, str] | None:
        """The binding of ``atom``'s variables under which it is ``fact`` (``None``: none, or ill-typed)."""
        binding: dict[str, str] = {}
        for arg, allowed, value in zip(self.atom.args, self.types, fact[1:]):
            if allowed is None:
                if arg != value:
                    return None
            elif arg in binding:
                if binding[arg] != value:
                    return None
            elif value in allowed:
                binding[arg] = value
            else:
                return None
        return binding


def _delta_joins(sim: Simulator, schema, pre: Formula) -> tuple[list[_DeltaJoin], frozenset[GroundAtom]]:
    """The :class:`_DeltaJoin` of each positive precondition atom with variables, and the variable-free ones."""
    parts = conjuncts(pre)
    types = dict(schema.parameters)
    joins = []
    for i, part in enumerate(parts):
        if isinstance(part, Atom) and part.variables():
            bound = part.variables()
            rest = Query(sim, tuple(p for p in schema.parameters if p[0] not in bound), And(parts[:i] + parts[i + 1 :]))
            arg_types = tuple(sim.typed_objects(types[a]) if a in types else None for a in part.args)
            joins.append(_DeltaJoin(part, arg_types, rest))
    ground = frozenset(part.ground({}) for part in parts if isinstance(part, Atom) and not part.variables())
    return joins, ground


class _Grounder:
    """The reachability fixpoint behind a :class:`Grounding` (thrown away once it is reached)."""

    def __init__(self, sim: Simulator, conditional: str) -> None:
        task = sim.task
        self.task = task
        self.budget = sim.budget
        self.conditional = conditional
        self.conditional_count = 0  # ground conditional effects built in the last pass
        self.schemas = [(s, relax(s.precondition)) for s in task.actions]
        self.preconditions = {s.name: Query(sim, s.parameters, pre) for s, pre in self.schemas}
        self.delta_joins = {s.name: _delta_joins(sim, s, pre) for s, pre in self.schemas}
        self.effects = {s.name: [_EffectQuery.of(sim, g) for g in s.effects] for s in task.actions}
        # per schema: its relaxed precondition's positive atoms and its unconditional adds, grounded per action
        self.pre_atoms = {s.name: [p for p in conjuncts(pre) if isinstance(p, Atom)] for s, pre in self.schemas}
        self.unconditional_adds = {
            s.name: [a for e in self.effects[s.name] if e.unconditional for a in e.group.adds] for s in task.actions
        }
        self.grounded: dict[GroundAction, GroundedAction] = {}

    def run(self, seed: frozenset[GroundAtom]) -> set[GroundAtom]:
        """Alternate two fixpoints until neither adds an atom: preconditions with unconditional adds
        (cheap, many rounds), then one pass over the conditional effects. Returns the reachable atoms."""
        reach: set[GroundAtom] = set(seed)
        new_atoms: set[GroundAtom] | None = None  # the first round joins everything
        while True:
            self._close_unconditional(reach, new_atoms)
            new_atoms = self._conditional_pass(reach)
            if not new_atoms:
                return reach
            reach |= new_atoms

    def _close_unconditional(self, reach: set[GroundAtom], delta: set[GroundAtom] | None) -> None:
        """Ground every action ``reach`` enables, adding their unconditional adds to ``reach`` until none is new.

        ``delta``: the atoms new since every binding in the rest of ``reach`` was joined (``None``: none was)."""
        budget, countdown = self.budget, CHECK_EVERY
        state = GrowingAtoms(reach)
        while True:
            new_by_predicate: dict[str, list[GroundAtom]] | None = None
            if delta is not None:
                new_by_predicate = {}
                for atom in delta:
                    new_by_predicate.setdefault(atom[0], []).append(atom)
            new_atoms: set[GroundAtom] = set()
            for schema, _ in self.schemas:
                names = schema.parameter_names
                pre_atoms, add_atoms = self.pre_atoms[schema.name], self.unconditional_adds[schema.name]
                for b in self._new_bindings(schema.name, state, delta, new_by_predicate):
                    countdown -= 1
                    if not countdown:
                        countdown = CHECK_EVERY
                        budget.check("grounding")
                        self._check_size()
                    action = GroundAction(schema.name, tuple(b[n] for n in names))
                    if action in self.grounded:
                        continue
                    uncond = {a.ground(b) for a in add_atoms}
                    self.grounded[action] = GroundedAction([a.ground(b) for a in pre_atoms], uncond, [], b)
                    new_atoms.update(a for a in uncond if a not in reach)
            if not new_atoms:
                return
            reach |= new_atoms
            state.update(new_atoms)
            delta = new_atoms

    def _new_bindings(
        self,
        name: str,
        state: GrowingAtoms,
        delta: set[GroundAtom] | None,
        new_by_predicate: dict[str, list[GroundAtom]] | None,
    ) -> Iterable[dict[str, str]]:
        """The bindings of schema ``name``'s relaxed precondition in ``state`` that use an atom of ``delta``
        (every binding where ``delta`` is ``None``), some more than once."""
        joins, ground = self.delta_joins[name]
        if delta is None or new_by_predicate is None or not ground.isdisjoint(delta):
            yield from self.preconditions[name].solutions(state, {})
            return
        for join in joins:
            for fact in new_by_predicate.get(join.atom.predicate, ()):
                binding = join.bindings(fact)
                if binding is not None:
                    yield from join.rest.solutions(state, binding)

    def _conditional_pass(self, reach: set[GroundAtom]) -> set[GroundAtom]:
        """Ground every action's conditional effects in ``reach``; the atoms they add that are new."""
        state = State(reach)
        new_atoms: set[GroundAtom] = set()
        # In "needed" mode a conditional effect whose every add is already reached in all
        # its type-correct groundings cannot matter: skip grounding it (often most of the work).
        skip = {
            (schema.name, k)
            for schema in self.task.actions
            for k, effect in enumerate(self.effects[schema.name])
            if self.conditional != "all"
            and effect.group.adds
            and not effect.unconditional
            and _saturated(self.task, schema, effect.group, reach)
        }
        budget, countdown = self.budget, CHECK_EVERY
        self.conditional_count = 0
        for action, ground in self.grounded.items():
            ground.conditional.clear()
            for k, effect in enumerate(self.effects[action.name]):
                if not effect.group.adds or effect.unconditional or (action.name, k) in skip:
                    continue
                for eb in effect.query.solutions(state, ground.binding):
                    countdown -= 1
                    if not countdown:
                        countdown = CHECK_EVERY
                        budget.check("grounding")
                        self._check_size()
                    adds = [a.ground(eb) for a in effect.group.adds]
                    ground.conditional.append(ConditionalAdd(positive_atoms(effect.condition, eb), adds))
                    self.conditional_count += 1
                    new_atoms.update(a for a in adds if a not in reach)
        return new_atoms

    def _check_size(self) -> None:
        """Refuse the task once its ground actions and conditional effects pass ``max_grounding``: the bound
        checked before grounding counts actions only, and a ``forall`` effect multiplies what each one holds."""
        limit = self.budget.max_grounding
        built = len(self.grounded) + self.conditional_count
        if limit is not None and built > limit:
            what = "grounds to more than {limit} actions and conditional effects"
            raise grounding_too_large(self.task, what, limit)


class Grounding:
    """Reachable ground actions as relaxed operators over integer atom ids (see the module docstring)."""

    def __init__(self, sim: Simulator, conditional: str, seed: frozenset[GroundAtom]) -> None:
        if conditional not in ("needed", "all", "none"):
            raise ValueError("conditional must be 'needed', 'all' or 'none'")
        self.budget = sim.budget
        grounder = _Grounder(sim, conditional)
        reach = grounder.run(seed)
        grounder._check_size()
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

    def estimated_bytes(self) -> int:
        """About how much memory this grounding holds (its atoms, actions, operators and their indexes)."""
        ids = sum(len(op.pre) + len(op.adds) for op in self.ops)
        return ATOM_BYTES * len(self.reachable) + ACTION_BYTES * len(self.actions) + OP_BYTES * len(self.ops) + 16 * ids

    def _operators(self, grounded: dict[GroundAction, GroundedAction], conditional: str) -> list[RelaxedOperator]:
        unconditional_adds = {a for g in grounded.values() for a in g.unconditional_adds}
        aid = self.atom_id

        def ids(atoms: Iterable[GroundAtom]) -> set[int]:
            return {aid[a] for a in atoms if a in aid}

        ops: list[RelaxedOperator] = []
        budget = self.budget
        for index, action in enumerate(self.actions):
            if not index % CHECK_EVERY:
                budget.check("grounding")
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


# Above this many type-correct fluent atoms grounding starts from the initial state. Seeded with all of them, the
# grounding of a 10x spanner problem (6,462 atoms) made the first action wait 7.8 s; from its init, 0.4 s. Below it
# sit the bundled domains' training sizes (the largest, logistics, 1,250), whose problems share their groundings.
_SUPERSET_LIMIT = 1_500
# The bytes of one reachable atom (its tuple, its set and id entries), ground action and relaxed operator,
# fitted with tracemalloc on blocksworld, gripper and logistics groundings; 16 more per atom id an operator holds.
ATOM_BYTES, ACTION_BYTES, OP_BYTES = 250, 150, 200


def _seed_atoms(task) -> tuple[frozenset[GroundAtom], bool]:
    """Where grounding starts: static facts plus every type-correct fluent atom when there are few.

    Starting from that superset makes the grounding independent of the initial
    state (so problems that share objects and static facts share it) and reaches
    its fixpoint in one round; unreachable operators it adds never fire in h_add.
    With too many fluent atoms, the initial state itself is used.
    """
    static = task.static_predicates
    fluent = [(name, types) for name, types in task.predicates.items() if name not in static]
    if grounds_from_init(task):
        return frozenset(task.init), False
    atoms = {a for a in task.init if a[0] in static}
    for name, types in fluent:
        atoms.update((name, *args) for args in itertools.product(*(task.objects_of(t) for t in types)))
    return frozenset(atoms), True


def grounds_from_init(task) -> bool:
    """Whether grounding starts from the initial state (more than :data:`_SUPERSET_LIMIT` type-correct fluent atoms),
    not from every type-correct fluent atom (:func:`_seed_atoms`)."""
    total = 0
    for name, types in task.predicates.items():
        if name not in task.static_predicates:
            total += math.prod(len(task.objects_of(t)) for t in types)
    return total > _SUPERSET_LIMIT


GROUNDING_CACHE_BYTES = 192 * MIB  # groundings kept for later tasks (of the 240 MiB in all: gideon_cd.pddl.sized_cache)
_CACHE: SizedCache[tuple, Grounding] = SizedCache(GROUNDING_CACHE_BYTES)


def grounding_for(sim: Simulator, conditional: str = "needed") -> Grounding:
    """The :class:`Grounding` of ``sim``'s task, shared with earlier tasks of the same domain, objects and statics.

    Under ``sim.budget``: a task whose :func:`grounding_bound` passes ``max_grounding`` is refused at once
    (:class:`~gideon_cd.errors.LimitError`), and grounding stops with
    :class:`~gideon_cd.errors.TimeLimitReached` or :class:`~gideon_cd.errors.WorkCancelled` when the
    request runs out of time or is cancelled.
    """
    task = sim.task
    check_grounding_size(sim)
    seed, shared = _seed_atoms(task)
    key = (task.domain_text, tuple(sorted(task.objects.items())), seed if shared else frozenset(task.init), conditional)
    found = _CACHE.get(key)
    if found is not None:
        return found
    grounding = Grounding(sim, conditional, seed)
    key_bytes = len(task.domain_text) + 120 * len(task.objects) + 50 * len(key[2])
    _CACHE.put(key, grounding, grounding.estimated_bytes() + key_bytes)
    return grounding


def check_grounding_size(sim: Simulator) -> None:
    """Refuse ``sim``'s task (:class:`~gideon_cd.errors.LimitError`) where its :func:`grounding_bound` passes
    ``sim.budget.max_grounding``: a planner whose prompts ground the task asks this before anything slower."""
    limit = sim.budget.max_grounding
    if limit is not None and grounding_bound(sim, cap=limit, budget=sim.budget) > limit:
        what = "could ground to more than {limit} actions (counted from its objects' types and the initial facts "
        what += "no action can change)"
        raise grounding_too_large(sim.task, what, limit)


def grounding_bound(sim: Simulator, cap: int | None = None, budget: Budget | None = None) -> int:
    """At most how many ground actions ``sim``'s task has, counted without grounding it (counting stops above ``cap``).

    Per schema: the bindings of its parameters that the unchanging atoms of its relaxed precondition
    allow (joined in the problem's initial facts), times the objects of each parameter's type that no
    such atom binds. An atom is unchanging where its predicate is static; and where the grounding starts
    from the initial state (:func:`grounds_from_init`), also where no action's effect on its predicate can
    take arguments of its types (spanner's ``(at ?n ?l)`` for a nut: only men and spanners move; a grounding
    seeded with every type-correct atom holds the others too). No reachable action can break an unchanging
    precondition, so every grounding has at most this many actions; where nothing unchanging constrains a
    schema (blocksworld's ``stack``), it is the product of its parameters' type sizes.
    """
    task = sim.task
    changes = _effect_argument_types(task) if grounds_from_init(task) else None  # else every fluent atom is seeded
    static = task.static_predicates  # with changes, an unchanging atom may be of any predicate: all of init
    facts = State(task.init) if changes is not None else State(a for a in task.init if a[0] in static)
    total = 0
    for schema in task.actions:
        types = dict(schema.parameters)
        atoms = [
            p
            for p in conjuncts(relax(schema.precondition))
            if isinstance(p, Atom) and _unchanging(task, p, types, changes)
        ]
        bound = {v for a in atoms for v in a.variables()}
        free = 1
        for name, typ in schema.parameters:
            if name not in bound:
                free *= len(task.objects_of(typ))
        if free == 0:
            continue
        room = None if cap is None else (cap - total) // free + 1  # bindings past which the cap is passed
        total += _static_bindings(sim, schema.parameters, atoms, facts, room, budget) * free
        if cap is not None and total > cap:
            return total
    return total


def _effect_argument_types(task) -> dict[str, list[tuple[str, ...]]]:
    """Per predicate, the argument types of every atom of it that an action's effect adds or deletes."""
    found: dict[str, list[tuple[str, ...]]] = {}
    for schema in task.actions:
        for group in schema.effects:
            types = {**dict(schema.parameters), **dict(group.variables)}
            for atom in group.adds + group.deletes:
                found.setdefault(atom.predicate, []).append(tuple(_term_type(task, a, types) for a in atom.args))
    return found


def _term_type(task, term: str, types: dict[str, str]) -> str:
    """A schema's term's type: its variable's, or its constant's."""
    return types[term] if term in types else task.objects.get(term, "object")


def _unchanging(task, atom: Atom, types: dict[str, str], changes: dict[str, list[tuple[str, ...]]] | None) -> bool:
    """Whether ``atom`` (a precondition's, its schema's variables typed by ``types``) holds in a reachable state only
    where it holds initially: its predicate is static, or (``changes`` given: :func:`_effect_argument_types`) no
    effect on it takes arguments that share objects with its own at every place (one type the other's subtype)."""
    if atom.predicate in task.static_predicates:
        return True
    if changes is None:
        return False
    mine = [_term_type(task, a, types) for a in atom.args]
    return not any(
        all(task.is_subtype(a, b) or task.is_subtype(b, a) for a, b in zip(mine, theirs, strict=True))
        for theirs in changes.get(atom.predicate, ())
    )


def _static_bindings(
    sim: Simulator, parameters: tuple[tuple[str, str], ...], atoms: list[Atom], facts: State, room: int | None, budget
) -> int:
    """How many bindings of ``parameters``' variables in ``atoms`` the static ``facts`` allow (stopping at ``room``).

    The atoms fall into groups that share no variable (logistics' ``(obj ?o) (truck ?t) (location ?l)``: three),
    and the count is the product of each group's own, so only the bindings within a group are enumerated,
    never their cross product (which at 10x logistics was a few million bindings, seconds of a plan's start).
    """
    count = 1
    for group in _variable_groups(atoms):
        names = {v for a in group for v in a.variables()}
        joined = tuple((n, t) for n, t in parameters if n in names)
        found = 0
        limit = None if room is None else -(-room // count)  # the group's count past which the product passes room
        for i, _ in enumerate(Query(sim, joined, And(tuple(group))).solutions(facts, {})):
            found += 1
            if budget is not None and not i % CHECK_EVERY:
                budget.check("counting the ground actions")
            if limit is not None and found >= limit:
                break
        count *= found
        if count == 0 or (room is not None and count >= room):
            return count
    return count


def _variable_groups(atoms: list[Atom]) -> list[list[Atom]]:
    """``atoms`` in groups connected by shared variables, each group in the atoms' order, groups by first atom."""
    groups: list[tuple[set[str], list[Atom]]] = []
    for atom in atoms:
        names = set(atom.variables())
        touching = [g for g in groups if g[0] & names]
        merged = (names.union(*(g[0] for g in touching)), [a for g in touching for a in g[1]] + [atom])
        groups = [g for g in groups if not g[0] & names] + [merged]
    order = {id(a): i for i, a in enumerate(atoms)}
    return sorted((sorted(g[1], key=lambda a: order[id(a)]) for g in groups), key=lambda g: order[id(g[0])])


def grounding_too_large(task, what: str, limit: int) -> LimitError:
    """The refusal of ``task``, which ``what`` says (``"grounds to more than {limit} actions"``), naming the limit
    and how to raise it."""
    return LimitError(
        f"the problem {what.format(limit=f'{limit:,}')}, the grounding limit (max_grounding); raise it with "
        '--max-grounding (max_grounding= in plan(), "max_grounding" over HTTP)',
        file=task.problem_file or None,
    )
