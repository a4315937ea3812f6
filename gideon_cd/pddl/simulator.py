"""The symbolic simulator: states, lifted successor generation, effects, goal test.

Successors are found without grounding: a precondition's positive atoms are
joined against the facts of the state (choosing at each step the atom with the
fewest candidate facts, checking every other conjunct as soon as its variables
are bound), so only bindings that can hold are ever built. The same query
engine binds the variables of ``forall``/``when`` effects and of quantified
formulas. Effects follow VAL and Fast Downward: every condition is evaluated in
the state before the action, deletes are applied before adds.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

from gideon_cd.errors import InapplicableActionError
from gideon_cd.pddl.logic import (
    And,
    Atom,
    Binding,
    Equals,
    Formula,
    GroundAtom,
    Not,
    Or,
    Quantified,
    conjuncts,
    format_atom,
    format_formula,
    free_variables,
    is_variable,
)
from gideon_cd.pddl.task import ActionSchema, Task


class State(frozenset):
    """An immutable, hashable set of ground atoms (tuples ``(predicate, *args)``).

    ``frozenset`` caches its hash, so states are cheap to hash and compare; the
    per-predicate index the successor generator needs is built once per state.
    """

    __slots__ = ("_index", "_by_argument")

    def index(self) -> dict[str, list[GroundAtom]]:
        """The atoms of each predicate, in sorted order."""
        try:
            return self._index
        except AttributeError:
            index: dict[str, list[GroundAtom]] = {}
            for atom in sorted(self):
                index.setdefault(atom[0], []).append(atom)
            self._index = index
            return index

    def matching(self, predicate: str, position: int, value: str) -> list[GroundAtom]:
        """The atoms of ``predicate`` whose argument ``position`` (1-based) is ``value``; built lazily."""
        try:
            tables = self._by_argument
        except AttributeError:
            tables = self._by_argument = {}
        table = tables.get((predicate, position))
        if table is None:
            table = tables[(predicate, position)] = {}
            for atom in self.index().get(predicate, ()):
                table.setdefault(atom[position], []).append(atom)
        return table.get(value, [])

    def __repr__(self) -> str:
        return "State({" + ", ".join(format_atom(a) for a in sorted(self)) + "})"


@dataclass(frozen=True, order=True)
class GroundAction:
    """An action schema applied to objects; ``str()`` is the canonical ``(name arg1 ... argn)``."""

    name: str
    args: tuple[str, ...]

    def __str__(self) -> str:
        return "(" + " ".join((self.name, *self.args)) + ")"


class _Query:
    """All bindings of typed ``variables`` under which a condition holds, given outer bindings."""

    def __init__(self, simulator: Simulator, variables: tuple[tuple[str, str], ...], condition: Formula) -> None:
        self.sim = simulator
        self.variables = variables
        self.types = dict(variables)
        self.joins: list[Atom] = []
        self.filters: list[tuple[Formula, frozenset[str]]] = []
        own = set(self.types)
        for part in conjuncts(condition):
            if isinstance(part, Atom) and part.variables() & own:
                self.joins.append(part)
            else:
                self.filters.append((part, free_variables(part) & own))

    def solutions(self, state: State, outer: Binding) -> Iterator[dict[str, str]]:
        if not isinstance(state, State):
            state = State(state)  # a plain set of atoms (e.g. ``state | {atom}``) is accepted too
        binding = dict(outer)
        for name in self.types:
            binding.pop(name, None)  # inner variables shadow outer ones of the same name
        ready = [f for f, vs in self.filters if not vs]
        if all(self.sim.holds(f, state, binding) for f in ready):
            yield from self._search(state, binding, self.joins, [(f, vs) for f, vs in self.filters if vs])

    def _search(self, state, binding, joins, filters) -> Iterator[dict[str, str]]:
        if not joins:
            yield from self._enumerate(state, binding, filters)
            return
        best, candidates = 0, None
        for i, atom in enumerate(joins):
            facts = self._candidates(state, atom, binding)
            if facts is None:  # every argument bound: a membership test
                best, candidates = i, None
                break
            if candidates is None or len(facts) < len(candidates):
                best, candidates = i, facts
                if not facts:
                    return
        atom = joins[best]
        rest = joins[:best] + joins[best + 1 :]
        if candidates is None:
            if atom.ground(binding) in state:
                yield from self._search(state, binding, rest, filters)
            return
        objects_of = self.sim.typed_objects
        for fact in candidates:
            new = self._unify(atom.args, fact, binding, objects_of)
            if new is None:
                continue
            extended = {**binding, **new}
            remaining = self._check_ready(state, extended, filters)
            if remaining is not None:
                yield from self._search(state, extended, rest, remaining)

    def _check_ready(self, state, binding, filters) -> list | None:
        """Test the filters whose variables are now all bound; the others remain (``None``: one failed).

        Filters waiting for a variable are bound only by a later step, so each is
        tested exactly once, as soon as it can be.
        """
        remaining = []
        for f, vs in filters:
            if vs <= binding.keys():
                if not self.sim.holds(f, state, binding):
                    return None
            else:
                remaining.append((f, vs))
        return remaining

    @staticmethod
    def _candidates(state: State, atom: Atom, binding: Binding) -> list[GroundAtom] | None:
        """Facts that can match ``atom``: those agreeing on its most selective bound argument.

        ``None`` when every argument is bound (the caller tests membership instead).
        """
        best = None
        unbound = False
        for position, arg in enumerate(atom.args, 1):
            value = binding.get(arg) if arg[0] == "?" else arg
            if value is None:
                unbound = True
                continue
            facts = state.matching(atom.predicate, position, value)
            if best is None or len(facts) < len(best):
                best = facts
        if not unbound:
            return None
        return state.index().get(atom.predicate, []) if best is None else best

    def _unify(self, args, fact, binding, objects_of) -> dict[str, str] | None:
        new: dict[str, str] = {}
        for arg, value in zip(args, fact[1:]):
            if is_variable(arg) and arg in self.types:
                current = binding.get(arg, new.get(arg))
                if current is None:
                    if value not in objects_of(self.types[arg]):
                        return None
                    new[arg] = value
                elif current != value:
                    return None
            elif binding.get(arg, arg) != value:
                return None
        return new

    def _enumerate(self, state, binding, filters) -> Iterator[dict[str, str]]:
        """Bind what the joins left unbound by trying every object of the variable's type."""
        unbound = [name for name in self.types if name not in binding]
        if not unbound:
            if all(self.sim.holds(f, state, binding) for f, _ in filters):
                yield binding
            return
        name = unbound[0]
        for obj in self.sim.task.objects_of(self.types[name]):
            extended = {**binding, name: obj}
            remaining = self._check_ready(state, extended, filters)
            if remaining is not None:
                yield from self._enumerate(state, extended, remaining)


class Simulator:
    """Successor generation and effect application for one :class:`Task`."""

    def __init__(self, task: Task) -> None:
        self.task = task
        self._typed_sets = {t: frozenset(objs) for t, objs in task.objects_by_type.items()}
        self._preconditions = {a.name: _Query(self, a.parameters, a.precondition) for a in task.actions}
        self._effects = {a.name: [(_Query(self, g.variables, g.condition), g) for g in a.effects] for a in task.actions}
        self._quantifiers: dict[Quantified, _Query] = {}
        self.initial_state = State(task.init)

    def typed_objects(self, type_name: str) -> frozenset[str]:
        return self._typed_sets.get(type_name, frozenset())

    # --- formulas ------------------------------------------------------------------------------

    def holds(self, formula: Formula, state: State, binding: Binding) -> bool:
        """Whether ``formula`` is true in ``state`` under ``binding`` (closed-world)."""
        if isinstance(formula, Atom):
            return formula.ground(binding) in state
        if isinstance(formula, Not):
            return not self.holds(formula.arg, state, binding)
        if isinstance(formula, And):
            return all(self.holds(p, state, binding) for p in formula.parts)
        if isinstance(formula, Or):
            return any(self.holds(p, state, binding) for p in formula.parts)
        if isinstance(formula, Equals):
            return binding.get(formula.left, formula.left) == binding.get(formula.right, formula.right)
        query = self._quantifiers.get(formula)
        if query is None:
            body = formula.body if formula.kind == "exists" else Not(formula.body)
            query = self._quantifiers[formula] = _Query(self, formula.variables, body)
        found = next(query.solutions(state, binding), None) is not None
        return found if formula.kind == "exists" else not found

    # --- actions -------------------------------------------------------------------------------

    def applicable(self, state: State) -> list[GroundAction]:
        """Every ground action applicable in ``state``, schemas in domain order, then by arguments."""
        result = []
        for schema in self.task.actions:
            names = schema.parameter_names
            found = {
                GroundAction(schema.name, tuple(b[n] for n in names))
                for b in self._preconditions[schema.name].solutions(state, {})
            }
            result.extend(sorted(found))
        return result

    def schema(self, action: GroundAction) -> ActionSchema:
        return self.task.action_by_name[action.name]

    def binding(self, action: GroundAction) -> dict[str, str]:
        return dict(zip(self.schema(action).parameter_names, action.args))

    def is_applicable(self, state: State, action: GroundAction) -> bool:
        """Whether ``action`` is well formed (known name, arity, typed objects) and its precondition holds."""
        schema = self.task.action_by_name.get(action.name)
        if schema is None or len(action.args) != len(schema.parameters):
            return False
        if any(arg not in self.typed_objects(typ) for arg, (_, typ) in zip(action.args, schema.parameters)):
            return False
        return self.holds(schema.precondition, state, self.binding(action))

    def false_preconditions(self, state: State, action: GroundAction) -> list[str]:
        """The top-level precondition conjuncts of ``action`` false in ``state``, as ground text, each once."""
        schema = self.schema(action)
        binding = self.binding(action)
        false = [
            format_formula(part, binding)
            for part in conjuncts(schema.precondition)
            if not self.holds(part, state, binding)
        ]
        return list(dict.fromkeys(false))  # two conjuncts can ground to the same atom

    def apply(self, state: State, action: GroundAction, *, check: bool = True) -> State:
        """The state after ``action``; raises :class:`InapplicableActionError` if it is not applicable.

        ``check=False`` skips the test for callers that already made it (the validator).
        """
        if check and not self.is_applicable(state, action):
            schema = self.task.action_by_name.get(action.name)
            why = "unknown action, wrong arity or ill-typed arguments"
            if schema is not None and len(action.args) == len(schema.parameters):
                false = self.false_preconditions(state, action)
                why = "precondition false: " + " ".join(false) if false else why
            raise InapplicableActionError(f"{action} is not applicable: {why}")
        binding = self.binding(action)
        adds: set[GroundAtom] = set()
        deletes: set[GroundAtom] = set()
        for query, group in self._effects[action.name]:
            for b in query.solutions(state, binding):
                deletes.update(atom.ground(b) for atom in group.deletes)
                adds.update(atom.ground(b) for atom in group.adds)
        if not adds and not deletes:
            return state if isinstance(state, State) else State(state)
        return State((state - deletes) | adds)

    def successors(self, state: State) -> Iterable[tuple[GroundAction, State]]:
        for action in self.applicable(state):
            yield action, self.apply(state, action, check=False)

    # --- goal ----------------------------------------------------------------------------------

    def goal_reached(self, state: State) -> bool:
        return self.holds(self.task.goal, state, {})

    def unmet_goals(self, state: State) -> list[str]:
        """The goal's top-level conjuncts that are false in ``state``, as PDDL text."""
        return [format_formula(part) for part in conjuncts(self.task.goal) if not self.holds(part, state, {})]
