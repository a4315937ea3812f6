"""The symbolic simulator: lifted successor generation, effects, goal test (states: :mod:`gideon_cd.pddl.state`).

Successors are found without grounding: a precondition's positive atoms are
joined against the facts of the state by :class:`~gideon_cd.pddl.query.Query`
(choosing at each step the atom with the fewest candidate facts, checking every
other conjunct as soon as its variables are bound), so only bindings that can
hold are ever built. The same query engine binds the variables of
``forall``/``when`` effects and of quantified formulas. Effects follow VAL and
Fast Downward: every condition is evaluated in the state before the action,
deletes are applied before adds.
"""

from __future__ import annotations

from collections.abc import Sequence

from gideon_cd.errors import InapplicableActionError
from gideon_cd.pddl.budget import Budget
from gideon_cd.pddl.logic import (
    TRUE,
    And,
    Atom,
    Binding,
    EffectGroup,
    Equals,
    Formula,
    GroundAction,
    GroundAtom,
    Not,
    Or,
    Quantified,
    conjuncts,
    format_formula,
)
from gideon_cd.pddl.query import Query
from gideon_cd.pddl.sized_cache import MIB, SizedCache
from gideon_cd.pddl.state import State
from gideon_cd.pddl.task import ActionSchema, Task

SUCCESSORS_BYTES = 16 * MIB
"""The successors one simulator keeps (by estimated bytes: about 60 an atom of each state). A plan asks for the
same states' successors again: its decoding expands each state it writes from, its shortening each state on the
plan, its search the states it meets again."""


class Simulator:
    """Successor generation and effect application for one :class:`Task`.

    ``budget`` is what the request this simulator serves may spend (:class:`~gideon_cd.pddl.budget.Budget`;
    default: no time limit, the default grounding size limit). The simulator's own steps are short and
    do not check it; the long work built on it does (grounding and h_FF in
    :mod:`gideon_cd.planners.relaxed`, :mod:`gideon_cd.pddl.shorten`).
    """

    def __init__(self, task: Task, budget: Budget | None = None) -> None:
        self.task = task
        self.budget = Budget() if budget is None else budget
        self._typed_sets = {t: frozenset(objs) for t, objs in task.objects_by_type.items()}
        self._preconditions = {a.name: Query(self, a.parameters, a.precondition) for a in task.actions}
        self._effects = {a.name: _compiled_effects(self, a.effects) for a in task.actions}
        self._successors: SizedCache[State, list[tuple[GroundAction, State]]] = SizedCache(SUCCESSORS_BYTES)
        self._quantifiers: dict[Quantified, Query] = {}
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
            query = self._quantifiers[formula] = Query(self, formula.variables, body)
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
            for b in (binding,) if query is None else query.solutions(state, binding):
                deletes.update(atom.ground(b) for atom in group.deletes)
                adds.update(atom.ground(b) for atom in group.adds)
        if not adds and not deletes:
            return state if isinstance(state, State) else State(state)
        return State((state - deletes) | adds)

    def successors(self, state: State) -> list[tuple[GroundAction, State]]:
        """Each action applicable in ``state`` (in :meth:`applicable`'s order) with the state after it.

        The recent states' lists are kept (:data:`SUCCESSORS_BYTES`); the caller must not change the list.
        """
        found = self._successors.get(state)
        if found is None:
            found = [(action, self.apply(state, action, check=False)) for action in self.applicable(state)]
            self._successors.put(state, found, sum(100 + 60 * len(after) for _, after in found))
        return found

    # --- goal ----------------------------------------------------------------------------------

    def goal_reached(self, state: State) -> bool:
        return self.holds(self.task.goal, state, {})

    def unmet_goals(self, state: State) -> list[str]:
        """The goal's top-level conjuncts that are false in ``state``, as PDDL text."""
        return [format_formula(part) for part in conjuncts(self.task.goal) if not self.holds(part, state, {})]


def _compiled_effects(sim: Simulator, groups: Sequence[EffectGroup]) -> list[tuple[Query | None, EffectGroup]]:
    """Each effect group with the query that binds its variables under its condition, or ``None`` for a plain
    effect (no variables, no condition), which applies once under the action's own binding."""
    plain = [not g.variables and g.condition == TRUE for g in groups]
    return [(None if p else Query(sim, g.variables, g.condition), g) for p, g in zip(plain, groups, strict=True)]
