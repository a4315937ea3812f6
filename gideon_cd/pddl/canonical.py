"""A user's problem in a known domain's names, with object names computed from its structure.

:func:`canonical_task` rewrites a user's problem into the known domain's names and gives every
object a name computed from the problem's structure (:func:`canonical_object_names`), so two
problems that differ only in names and order become the same canonical task; its
:class:`~gideon_cd.pddl.renaming.Renaming` maps the canonical plan back to the user's action
names, parameter order and object names. Some domains are symmetric (joint_bar read with
``angle-before`` backwards and ``increase``/``decrease`` swapped is joint_bar again; so is
miconic with ``up``/``down``): then a copy matches in several ways, and :func:`canonical_task`
takes the one that gives the smallest canonical problem, so the choice does not depend on the
user's names either.
"""

from __future__ import annotations

import dataclasses
import heapq
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from functools import cached_property

from gideon_cd.pddl.budget import CHECK_EVERY, Budget
from gideon_cd.pddl.domain_graph import (
    LabelledGraph,
    domain_graph_of,
    flattened,
    individualize,
    signature_types,
    target_cell,
)
from gideon_cd.pddl.logic import (
    And,
    Atom,
    Equals,
    Formula,
    GroundAtom,
    Not,
    Or,
    Quantified,
    format_formula,
    is_variable,
    name_index,
)
from gideon_cd.pddl.renaming import DomainMatch, Renaming, SymbolMap
from gideon_cd.pddl.task import Task, parse_task
from gideon_cd.pddl.writer import write_problem


def canonical_task(task: Task, match: DomainMatch, budget: Budget | None = None) -> tuple[Task, Renaming]:
    """``task``'s problem over the known domain, in its names and with canonical object names.

    The problem is written as PDDL text (objects by type, facts sorted, the goal's conjuncts
    sorted) and loaded against the known domain's file or text, so the result is a :class:`Task`
    over the bundled domain like any bundled problem. Two problems that differ only in names
    and order give the same canonical task (see :func:`canonical_object_names` for the limits).

    Where the known domain is symmetric (it maps onto itself with predicates or their arguments
    permuted, as joint_bar does), ``match`` is one of several equally exact matches, and which
    one a search finds depends on the user's names; so each is tried and the one that gives the
    smallest canonical problem is used: it is the returned renaming's ``match``. Objects no
    parameter or predicate argument can take are left out.

    ``budget`` (the request's) bounds the naming, whose colour refinement takes seconds on problems of
    a thousand objects: :class:`~gideon_cd.errors.TimeLimitReached` or
    :class:`~gideon_cd.errors.WorkCancelled` once it has run out.
    """
    _check_fits(task, match)
    variants = [_composed(match, symmetry) for symmetry in domain_graph_of(match.canonical).symmetries]
    best = min((_CanonicalProblem.of(task, variant, budget) for variant in variants), key=lambda p: p.key)
    known = match.canonical
    problem = dataclasses.replace(
        known, problem_name=task.problem_name or "problem", objects=best.declared, init=best.init, goal=best.goal
    )
    task = parse_task(
        known.domain_text,
        write_problem(problem),
        domain_file=known.domain_file or "<domain>",
        problem_file=task.problem_file or "<problem>",  # errors about the problem name the user's file
    )
    return task, Renaming(best.match, best.objects)


def renamed_problem(task: Task, objects: Mapping[str, str]) -> str:
    """``task``'s problem with its objects renamed by ``objects`` (the others kept), as PDDL text written as
    :func:`canonical_task` writes one (facts sorted, the goal's conjuncts sorted by their text in the new names)."""

    def rename(term: str) -> str:
        return objects.get(term, term)

    renamed = dataclasses.replace(
        task,
        objects={rename(o): t for o, t in task.objects.items()},
        init=frozenset((atom[0], *map(rename, atom[1:])) for atom in task.init),
        goal=_sorted_formula(_formula_to_canonical(task.goal, None, rename)),
    )
    return write_problem(renamed)


def _composed(match: DomainMatch, symmetry: DomainMatch) -> DomainMatch:
    """``match`` followed by a symmetry of its known domain."""

    def then(first: Mapping[str, SymbolMap], second: Mapping[str, SymbolMap]) -> dict[str, SymbolMap]:
        return {
            user: SymbolMap(second[m.name].name, tuple(m.order[i] for i in second[m.name].order))
            for user, m in first.items()
        }

    return dataclasses.replace(
        match,
        predicates=then(match.predicates, symmetry.predicates),
        actions=then(match.actions, symmetry.actions),
        types={t: symmetry.types[k] for t, k in match.types.items()},
        constants={c: symmetry.constants[k] for c, k in match.constants.items()},
    )


@dataclass(frozen=True)
class _CanonicalProblem:
    """A user problem in a match's names: the object names and the canonical objects, init and goal."""

    match: DomainMatch
    objects: dict[str, str]  # user object or constant -> canonical name
    declared: dict[str, str]  # canonical object -> known type: constants first, then by prefix and index
    init: frozenset[GroundAtom]
    goal: Formula

    @classmethod
    def of(cls, task: Task, match: DomainMatch, budget: Budget | None = None) -> _CanonicalProblem:
        init = frozenset(_atom_to_canonical(atom, match) for atom in task.init)
        goal = _formula_to_canonical(task.goal, match, lambda term: term)
        objects = {**match.constants, **canonical_object_names(task, match, init, goal, budget)}

        def rename(term: str) -> str:
            return objects.get(term, term)

        known = match.canonical
        declared = {c: known.objects[c] for c in sorted(known.domain_constants)}
        for user in sorted(objects.keys() - task.domain_constants, key=lambda o: _name_key(objects[o])):
            declared[objects[user]] = match.types[task.objects[user]]
        return cls(
            match,
            objects,
            declared,
            frozenset((atom[0], *map(rename, atom[1:])) for atom in init),
            _sorted_formula(_formula_to_canonical(goal, None, rename)),
        )

    @cached_property
    def key(self) -> tuple:
        """What the choice between symmetric matches minimises: the canonical problem itself."""
        return sorted(self.declared.items()), sorted(self.init), format_formula(self.goal)


def _check_fits(task: Task, match: DomainMatch) -> None:
    if set(task.predicates) != set(match.predicates) or {a.name for a in task.actions} != set(match.actions):
        raise ValueError(f"this match is for another domain than {task.domain_name!r}")


def _name_key(name: str) -> tuple[str, int]:
    """``obj12`` sorts as ``("obj", 12)``: canonical names in index order."""
    stem, index = name_index(name)
    return (stem, index or 0)


def _atom_to_canonical(atom: GroundAtom, match: DomainMatch) -> GroundAtom:
    symbol = match.predicates[atom[0]]
    return (symbol.name, *symbol.to_canonical(atom[1:]))


def _formula_to_canonical(
    formula: Formula, match: DomainMatch | None, rename: Callable[[str], str], depth: int = 0
) -> Formula:
    """``formula`` with predicates (and their argument order) and types mapped by ``match`` (when given)
    and objects renamed by ``rename``; bound variables become ``?v<depth>_<i>``, whatever the user called them.
    """
    if isinstance(formula, Atom):
        args = formula.args
        if match is not None:
            symbol = match.predicates[formula.predicate]
            return Atom(symbol.name, tuple(map(rename, symbol.to_canonical(args))))
        return Atom(formula.predicate, tuple(map(rename, args)))
    if isinstance(formula, Equals):
        return Equals(rename(formula.left), rename(formula.right))
    if isinstance(formula, Not):
        return Not(_formula_to_canonical(formula.arg, match, rename, depth))
    if isinstance(formula, (And, Or)):
        return type(formula)(tuple(_formula_to_canonical(p, match, rename, depth) for p in formula.parts))
    names = {name: f"?v{depth}_{i}" for i, (name, _) in enumerate(formula.variables)}
    variables = tuple((names[n], match.types[t] if match else t) for n, t in formula.variables)

    def inner(term: str) -> str:
        return names.get(term) or rename(term)

    return Quantified(formula.kind, variables, _formula_to_canonical(formula.body, match, inner, depth + 1))


def _sorted_formula(formula: Formula) -> Formula:
    """``formula`` with nested conjunctions and disjunctions flattened, their parts deduplicated and sorted."""
    if isinstance(formula, (And, Or)):
        parts = {format_formula(p): p for p in map(_sorted_formula, flattened(formula))}
        return type(formula)(tuple(parts[k] for k in sorted(parts)))
    if isinstance(formula, Not):
        return Not(_sorted_formula(formula.arg))
    if isinstance(formula, Quantified):
        return Quantified(formula.kind, formula.variables, _sorted_formula(formula.body))
    return formula


def canonical_object_names(
    task: Task, match: DomainMatch, init: Iterable[GroundAtom], goal: Formula, budget: Budget | None = None
) -> dict[str, str]:
    """A name for each object of ``task`` (constants excepted) that does not depend on the user's names.

    ``init`` and ``goal`` are the problem's in the known domain's predicates (objects still the
    user's). A name is a prefix and an index from 1 (``ball3``).

    The prefix is the object's known type where the known domain has several types. In a
    single-typed domain it is the static unary predicate that holds of the object and of the
    fewest objects (``airport`` before ``location``: the type predicates of untyped domains),
    else the domain's one type (``obj`` for ``object``).

    The indices of one prefix follow the static binary relations among its objects (a
    topological order: along a chain such as a corridor's ``link``, an order such as ``above``,
    round a ring such as joint_bar's ``angle-before``, from the start the problem's structure
    picks). A prefix with no such relation among its objects is named after those that have
    one, in the order of the objects its objects are statically related to (joint_bar's joints
    along the links they connect, miconic's passengers by origin and destination floor), so
    those facts come out the same in every problem where they can. Elsewhere and on ties the
    order is computed from the structure alone: colour
    refinement of the graph of objects and init and goal facts, individualising one object at a
    time where objects are left tied. Tied objects are usually interchangeable (a symmetry of the
    problem), and then it does not matter which one is taken first; where they are not (rare,
    highly regular problems) the first in declaration order is taken, so names can depend on it.
    ``budget`` bounds the refinement (see :func:`canonical_task`).
    """
    objects = _usable_objects(task)
    rank = _structural_rank(task, match, objects, init, goal, budget)
    prefixes = _prefixes(task, match, objects, init)
    static = match.canonical.static_predicates
    static_pairs = [atom for atom in init if len(atom) == 3 and atom[0] in static]
    relations = [atom[1:] for atom in static_pairs]
    pairs_of: dict[str, list[GroundAtom]] = defaultdict(list)  # object -> the static binary facts it is in
    for atom in static_pairs:
        for obj in set(atom[1:]):
            pairs_of[obj].append(atom)
    known = match.canonical
    reserved = set(known.type_parents) | set(known.predicates) | set(known.objects)
    names: dict[str, str] = {}
    groups = {prefix: [o for o in objects if prefixes[o] == prefix] for prefix in sorted(set(prefixes.values()))}
    related = {prefix: _related_within(members, relations) for prefix, members in groups.items()}
    for prefix in sorted(groups, key=lambda prefix: not related[prefix]):  # ordered groups first, then the rest
        members = groups[prefix]
        if related[prefix]:
            order = _along_relations(members, rank, relations)
        else:
            order = sorted(members, key=lambda o: (_relation_key(o, names, pairs_of[o]), rank[o]))
        index = 0
        for obj in order:
            index += 1
            while f"{prefix}{index}" in reserved:  # a predicate or type of that name, or prefixes ball/ball1
                index += 1
            names[obj] = f"{prefix}{index}"
            reserved.add(names[obj])
    return names


def _related_within(members: list[str], relations: Iterable[tuple[str, ...]]) -> bool:
    inside = set(members)
    return any(x in inside and y in inside and x != y for x, y in relations)


def _relation_key(obj: str, names: Mapping[str, str], pairs: Iterable[GroundAtom]) -> tuple:
    """How ``obj`` relates by its static binary facts ``pairs`` to objects already named: (predicate, position,
    their index)."""
    key = []
    for atom in pairs:
        position = atom.index(obj, 1)
        other = atom[3 - position]
        if other in names:
            key.append((atom[0], position, _name_key(names[other])))
    return tuple(sorted(key))


def _usable_objects(task: Task) -> list[str]:
    """The objects of ``task``'s problem that can fill a parameter or a predicate's argument.

    The others (an object of type ``object`` where every signature says ``block``) take part in
    nothing, and are left out of the canonical task, where they could (there ``block`` may be
    ``object``).
    """
    used = signature_types(task)
    return [
        o
        for o, t in task.objects.items()
        if o not in task.domain_constants and any(a in used for a in task.ancestors(t))
    ]


def _structural_rank(
    task: Task,
    match: DomainMatch,
    objects: list[str],
    init: Iterable[GroundAtom],
    goal: Formula,
    budget: Budget | None = None,
) -> dict[str, int]:
    """A total order of ``objects`` by colour refinement of the problem graph, individualising ties.

    Each refinement checks ``budget`` before every round (:meth:`LabelledGraph.refine`).
    """
    graph, elements = _problem_graph(task, match, objects, init, goal, budget)
    colors = graph.stable_colouring(budget)  # a problem's graph is made once: nothing to keep
    while (cell := target_cell([colors[elements[o]] for o in objects])) is not None:
        chosen = next(elements[o] for o in objects if colors[elements[o]] == cell)
        colors = graph.refine(individualize(colors, chosen), budget)
    return {o: colors[elements[o]] for o in objects}


def _along_relations(members: list[str], rank: Mapping[str, int], relations: Iterable[GroundAtom]) -> list[str]:
    """``members`` in topological order of the ``relations`` (pairs) among them, by ``rank`` on ties.

    Where every object left has a predecessor (a ring), the lowest-ranked one starts.
    """
    inside = set(members)
    successors: dict[str, set[str]] = {m: set() for m in members}
    for x, y in relations:
        if x in inside and y in inside and x != y:
            successors[x].add(y)
    waiting = Counter(y for ys in successors.values() for y in ys)
    ready = [(rank[m], m) for m in members if waiting[m] == 0]  # a heap: the lowest-ranked ready one next
    heapq.heapify(ready)
    by_rank = sorted(members, key=rank.__getitem__)  # where none is ready: the lowest-ranked one not placed
    lowest = 0
    placed: set[str] = set()
    order = []
    while len(order) < len(members):
        if ready:
            node = heapq.heappop(ready)[1]
        else:
            while by_rank[lowest] in placed:
                lowest += 1
            node = by_rank[lowest]
        order.append(node)
        placed.add(node)
        for y in successors[node]:
            waiting[y] -= 1
            if waiting[y] == 0 and y not in placed:
                heapq.heappush(ready, (rank[y], y))
    return order


def _problem_graph(
    task: Task,
    match: DomainMatch,
    objects: list[str],
    init: Iterable[GroundAtom],
    goal: Formula,
    budget: Budget | None = None,
) -> tuple[LabelledGraph, dict[str, int]]:
    """Objects (labelled by known type), constants (by known name), init and goal facts (by known predicate).

    ``budget`` is checked every :data:`~gideon_cd.pddl.budget.CHECK_EVERY` facts (a second per 100,000 facts).
    """
    graph = LabelledGraph()
    elements = {o: graph.add(f"object {match.types[task.objects[o]]}") for o in objects}
    elements.update({c: graph.add(f"constant {match.constants[c]}") for c in task.domain_constants})
    for i, atom in enumerate(init):
        if budget is not None and not i % CHECK_EVERY:
            budget.check("naming the problem's objects")
        graph.fact(f"init {atom[0]}", *(elements[a] for a in atom[1:]))
    for i, (path, atom) in enumerate(_goal_atoms(goal, "")):
        if budget is not None and not i % CHECK_EVERY:
            budget.check("naming the problem's objects")
        variables = ",".join(str(i) for i, a in enumerate(atom.args) if is_variable(a))
        label = f"goal {path} {atom.predicate} {variables}"
        graph.fact(label, *(elements[a] for a in atom.args if not is_variable(a)))
    return graph, elements


def _goal_atoms(formula: Formula, path: str) -> Iterator[tuple[str, Atom]]:
    """Every atom of a goal with the connectives above it (conjunctions, the usual case, leave no mark)."""
    if isinstance(formula, Atom):
        yield path, formula
    elif isinstance(formula, Not):
        yield from _goal_atoms(formula.arg, path + "!")
    elif isinstance(formula, Or):
        for part in formula.parts:
            yield from _goal_atoms(part, path + "|")
    elif isinstance(formula, And):
        for part in formula.parts:
            yield from _goal_atoms(part, path)
    elif isinstance(formula, Quantified):
        yield from _goal_atoms(formula.body, path + formula.kind[0])


def _prefixes(task: Task, match: DomainMatch, objects: list[str], init: Iterable[GroundAtom]) -> dict[str, str]:
    if domain_graph_of(match.canonical).typed:
        return {o: match.types[task.objects[o]] for o in objects}
    static = match.canonical.static_predicates
    holds: dict[str, list[str]] = {o: [] for o in objects}
    for atom in init:
        if len(atom) == 2 and atom[0] in static and atom[1] in holds:
            holds[atom[1]].append(atom[0])
    count = Counter(p for predicates in holds.values() for p in predicates)
    default = match.types[task.objects[objects[0]]] if objects else "object"
    default = "obj" if default == "object" else default
    return {o: min(holds[o], key=lambda p: (count[p], p), default=default) for o in objects}
