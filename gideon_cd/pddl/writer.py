"""Write a :class:`Task` back as canonical PDDL text.

Planners get this re-serialisation instead of the user's file, so quirks that
some parsers reject (``?j -joint``, upper case, odd comments) never reach them;
the problem generator writes its problems with :class:`ProblemWriter` and
replanning writes a problem whose initial state is the current one.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from gideon_cd.pddl.costs import Number
from gideon_cd.pddl.logic import And, Atom, EffectGroup, Formula, GroundAtom, format_atom, format_formula
from gideon_cd.pddl.task import ActionSchema, Task


def _typed(pairs: Iterable[tuple[str, str]]) -> str:
    return " ".join(f"{name} - {typ}" for name, typ in pairs)


def _effect_text(group: EffectGroup) -> str:
    """One group's literals; unconditional ones stand alone, others inside ``when``/``forall``."""
    literals = [format_formula(a) for a in group.adds] + [f"(not {format_formula(a)})" for a in group.deletes]
    if group.condition == And(()) and not group.variables:
        return " ".join(literals)
    body = literals[0] if len(literals) == 1 else "(and " + " ".join(literals) + ")"
    if group.condition != And(()):
        body = f"(when {format_formula(group.condition)} {body})"
    if group.variables:
        body = f"(forall ({_typed(group.variables)}) {body})"
    return body


def _cost_text(schema: ActionSchema) -> str:
    """The action's cost effect, ``(increase (total-cost) X)``, or nothing."""
    if schema.cost is None:
        return ""
    amount = format_formula(schema.cost) if isinstance(schema.cost, Atom) else str(schema.cost)
    return f"(increase (total-cost) {amount})"


def _action_text(schema: ActionSchema) -> str:
    effects = " ".join(part for part in [*(_effect_text(g) for g in schema.effects), _cost_text(schema)] if part)
    return (
        f"  (:action {schema.name}\n"
        f"    :parameters ({_typed(schema.parameters)})\n"
        f"    :precondition {format_formula(schema.precondition)}\n"
        f"    :effect (and {effects}))\n"
    )


_REQUIREMENTS = (
    "(:requirements :strips :typing :equality :negative-preconditions :disjunctive-preconditions "
    ":quantified-preconditions :conditional-effects{})"
)


def _functions_text(functions: Mapping[str, tuple[str, ...]]) -> str:
    declared = (
        "(" + " ".join([name, *(f"?x{i} - {t}" for i, t in enumerate(types))]) + ") - number"
        for name, types in functions.items()
    )
    return f"  (:functions {' '.join(declared)})\n" if functions else ""


def write_domain(task: Task) -> str:
    """The domain of ``task`` as PDDL text with canonical spelling."""
    types = " ".join(f"{t} - {parent}" for t, parent in task.type_parents.items() if parent is not None)
    constants = _typed((c, task.objects[c]) for c in sorted(task.domain_constants))
    predicates = " ".join(
        "(" + " ".join([name, *(f"?x{i} - {t}" for i, t in enumerate(types_))]) + ")"
        for name, types_ in task.predicates.items()
    )
    functions = task.domain.functions
    parts = [
        f"(define (domain {task.domain_name})\n",
        f"  {_REQUIREMENTS.format(' :action-costs' if functions else '')}\n",
        f"  (:types {types})\n",
        f"  (:constants {constants})\n" if constants else "",
        f"  (:predicates {predicates})\n",
        _functions_text(functions),
        *(_action_text(a) for a in task.actions),
        ")\n",
    ]
    return "".join(parts)


def write_problem(
    task: Task,
    init: Iterable[GroundAtom] | None = None,
    name: str | None = None,
) -> str:
    """The problem of ``task`` as PDDL text, optionally with another initial state (facts written sorted).

    The functions' values and the metric are the task's (action costs: no action changes them)."""
    objects = [(o, t) for o, t in task.objects.items() if o not in task.domain_constants]
    facts = sorted(task.init if init is None else init)
    costs = {"numeric": task.numeric, "minimize_cost": task.minimize_cost}
    return format_problem(name or task.problem_name, task.domain_name, objects, facts, task.goal, **costs)


def format_problem(
    name: str,
    domain_name: str,
    objects: Iterable[tuple[str, str]],
    init: Iterable[GroundAtom],
    goal: Formula,
    *,
    numeric: Mapping[GroundAtom, Number] | None = None,
    minimize_cost: bool = False,
) -> str:
    """A problem as canonical PDDL text from its parts: ``objects`` (name, type) grouped by type in
    first-seen order, the ``init`` facts in the order given, the ``goal`` formula; the functions'
    values ``numeric`` (written sorted, after the facts) and ``(:metric minimize (total-cost))``
    where ``minimize_cost`` (:mod:`gideon_cd.pddl.costs`)."""
    return ProblemWriter(domain_name)(name, objects, init, goal, numeric=numeric, minimize_cost=minimize_cost)


class ProblemWriter:
    """:func:`format_problem` for many problems of one domain whose init starts with the same facts.

    The generator writes thousands of problems that share the config's constant
    facts; they are formatted once here instead of once per problem.
    """

    def __init__(self, domain_name: str, leading_facts: Iterable[GroundAtom] = ()) -> None:
        self.domain_name = domain_name
        self._leading = [f"    {format_atom(a)}" for a in leading_facts]

    def __call__(
        self,
        name: str,
        objects: Iterable[tuple[str, str]],
        init: Iterable[GroundAtom],
        goal: Formula,
        *,
        numeric: Mapping[GroundAtom, Number] | None = None,
        minimize_cost: bool = False,
    ) -> str:
        """The problem whose init is the leading facts followed by ``init`` (and ``numeric``'s values)."""
        by_type: dict[str, list[str]] = {}
        for obj, typ in objects:
            by_type.setdefault(typ, []).append(obj)
        object_lines = "\n".join(f"    {' '.join(objs)} - {typ}" for typ, objs in by_type.items())
        values = [f"    (= {format_atom(term)} {value})" for term, value in sorted((numeric or {}).items())]
        facts = "\n".join([*self._leading, *(f"    {format_atom(a)}" for a in init), *values])
        return (
            f"(define (problem {name})\n"
            f"  (:domain {self.domain_name})\n"
            f"  (:objects\n{object_lines})\n"
            f"  (:init\n{facts})\n"
            f"  (:goal {format_formula(goal)})\n"
            + ("  (:metric minimize (total-cost))\n" if minimize_cost else "")
            + ")\n"
        )
