"""The query engine of the simulator: every binding of some variables under which a condition holds.

Successors, the variables of ``forall``/``when`` effects, quantified formulas and
the relaxed-plan grounding (:mod:`gideon_cd.planners.relaxed`) are all found by
one :class:`Query`, so nothing is ever grounded that cannot hold in the state.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING

from gideon_cd.pddl.logic import Atom, Binding, Formula, GroundAtom, conjuncts, free_variables, is_variable
from gideon_cd.pddl.state import GrowingAtoms, State

if TYPE_CHECKING:
    from gideon_cd.pddl.simulator import Simulator


class Query:
    """All bindings of typed ``variables`` under which ``condition`` holds, given outer bindings.

    The condition's top-level positive atoms that mention ``variables`` are the
    joins: each step binds variables from the facts of one atom, the one with
    the fewest candidate facts. Every other conjunct is a filter, tested as soon
    as its variables are bound. Variables no join binds are enumerated over
    their type's objects. ``simulator`` evaluates the filters
    (:meth:`Simulator.holds`) and knows the typed objects.

    Every binding of an action schema's parameters in ``state``::

        query = Query(sim, schema.parameters, schema.precondition)
        args = [tuple(b[name] for name in schema.parameter_names) for b in query.solutions(state, {})]
    """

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

    def solutions(self, state: State | GrowingAtoms, outer: Binding) -> Iterator[dict[str, str]]:
        """Each binding (``outer`` extended by ``variables``) under which the condition holds in ``state``."""
        if not isinstance(state, (State, GrowingAtoms)):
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
