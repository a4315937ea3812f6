"""Recognise a known domain in someone else's copy of it, and move problems and plans between the two.

Other people's copies of a bundled domain differ from ours in the names of predicates, actions,
parameters, types and constants, in case, in the order of everything (predicates, actions,
parameters, arguments, conjuncts, effects), and in typing: an untyped domain is also written with
``- object`` or with one user type everywhere. :func:`match_domain` recognises a domain by its
structure alone. Each domain is encoded as a labelled hypergraph whose elements are the
predicates and their argument positions, the actions and their parameters, the types, the
constants and the nodes of every precondition and effect (an ``and`` node is joined to its
conjuncts, never ordered). A bijection between the two graphs that maps every fact onto a fact
is searched by colour refinement with individualisation, the method of graph-isomorphism tools,
on graphs of a few hundred elements. Such a bijection *is* the renaming: it maps each predicate
to a known predicate and each argument position to a position (the argument permutation), each
action to an action and each parameter to a parameter, and the types and constants. Matching is
exact: every action's precondition and effects correspond under the maps. A domain whose type
predicates (``(ball ?b)``) play the part of types stays distinct from a typed copy.

:func:`canonical_task` rewrites a user's problem into the known domain's names and gives every
object a name computed from the problem's structure (:func:`canonical_object_names`), so two
problems that differ only in names and order become the same canonical task; its
:class:`Renaming` maps the canonical plan back to the user's action names, parameter order and
object names. Some domains are symmetric (joint_bar read with ``angle-before`` backwards and
``increase``/``decrease`` swapped is joint_bar again; so is miconic with ``up``/``down``): then
a copy matches in several ways, and :func:`canonical_task` takes the one that gives the
smallest canonical problem, so the choice does not depend on the user's names either.
"""

from __future__ import annotations

import dataclasses
import os
import threading
import zlib
from collections import Counter, OrderedDict
from collections.abc import Callable, Collection, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

from gideon_cd.pddl.logic import (
    TRUE,
    And,
    Atom,
    Equals,
    Formula,
    GroundAction,
    GroundAtom,
    Not,
    Or,
    Quantified,
    format_formula,
    is_variable,
    name_index,
)
from gideon_cd.pddl.source import Source, declared_name
from gideon_cd.pddl.task import ActionSchema, Task, parse_task, task_from_sources
from gideon_cd.pddl.writer import write_problem
from gideon_cd.resources import bundled_domains, domain_path

# --- the public types ----------------------------------------------------------------------------


@dataclass(frozen=True)
class SymbolMap:
    """Where one user predicate or action goes: the known domain's ``name`` and the argument ``order``.

    ``order[j]`` is the index of the user's argument that becomes argument ``j`` of ``name``.
    """

    name: str
    order: tuple[int, ...]

    def to_canonical(self, args: Sequence[str]) -> tuple[str, ...]:
        """The user's arguments in the known symbol's order."""
        return tuple(args[i] for i in self.order)

    def to_user(self, args: Sequence[str]) -> tuple[str, ...]:
        """The known symbol's arguments in the user's order."""
        user = [""] * len(self.order)
        for j, i in enumerate(self.order):
            user[i] = args[j]
        return tuple(user)


@dataclass(frozen=True)
class DomainMatch:
    """How a user's domain is one of the known domains (all names are the lower-case PDDL names).

    ``predicates`` and ``actions`` map every user symbol; ``types`` maps every user type (a type
    no predicate, parameter or constant uses goes where its nearest used ancestor goes; in a
    single-typed domain every type goes to the known domain's one type); ``constants`` maps the
    user's domain constants. ``canonical`` is the known domain, loaded with an empty problem.
    """

    domain: str
    predicates: dict[str, SymbolMap]
    actions: dict[str, SymbolMap]
    types: dict[str, str]
    constants: dict[str, str]
    canonical: Task = field(repr=False, compare=False)

    @property
    def is_identity(self) -> bool:
        """Whether the user's names already are the known domain's (the same domain, maybe reordered)."""
        symbols = {**self.predicates, **self.actions}
        return all(m.name == n and m.order == tuple(range(len(m.order))) for n, m in symbols.items()) and all(
            k == v for k, v in self.constants.items()
        )


@dataclass(frozen=True)
class Renaming:
    """The names of one user problem in its canonical task, and back.

    ``objects`` maps every user object and constant to its canonical name.
    """

    match: DomainMatch
    objects: dict[str, str]

    @cached_property
    def _user_objects(self) -> dict[str, str]:
        return {canonical: user for user, canonical in self.objects.items()}

    @cached_property
    def _user_actions(self) -> dict[str, tuple[str, SymbolMap]]:
        return {m.name: (user, m) for user, m in self.match.actions.items()}

    def action_to_user(self, action: GroundAction) -> GroundAction:
        """A step of a plan for the canonical task as the user's action, parameter order and objects.

        A step the canonical task has no such action for, or not with those objects (what free
        and grammar mode may write), is left as it was written: the validator reports it.
        """
        found = self._user_actions.get(action.name)
        if found is None or len(action.args) != len(found[1].order):
            return action
        user_name, symbol = found
        if any(a not in self._user_objects for a in action.args):
            return action
        return GroundAction(user_name, tuple(self._user_objects[a] for a in symbol.to_user(action.args)))

    def action_to_canonical(self, action: GroundAction) -> GroundAction:
        """A step in the user's names as a step of the canonical task."""
        symbol = self.match.actions[action.name]
        return GroundAction(symbol.name, tuple(self.objects[a] for a in symbol.to_canonical(action.args)))

    def plan_to_user(self, plan: Iterable[GroundAction]) -> list[GroundAction]:
        return [self.action_to_user(a) for a in plan]

    def object_to_user(self, name: str) -> str:
        return self._user_objects[name]


# --- matching --------------------------------------------------------------------------------------

SEARCH_BUDGET = 400
"""Search nodes :func:`match_domain` tries per candidate before it gives up (no match); the
bundled domains need at most a few dozen."""


def known_domains(own: Mapping[str, str] | None = None) -> dict[str, Path | Task]:
    """The bundled domains by name (``domains/<name>/domain.pddl``), the default candidates, then
    ``own`` (name -> domain text: a model's domains that are not bundled), loaded as domains."""
    bundled: dict[str, Path | Task] = {name: domain_path(name) for name in bundled_domains()}
    return {**bundled, **{name: domain_from_text(text) for name, text in (own or {}).items()}}


def match_domain(
    task: Task, candidates: Mapping[str, Task | str | os.PathLike] | None = None, *, budget: int = SEARCH_BUDGET
) -> DomainMatch | None:
    """The first candidate whose domain is ``task``'s domain up to renaming, with the renaming; else ``None``.

    ``candidates`` maps a name (reported as :attr:`DomainMatch.domain`) to a loaded :class:`Task`
    (only its domain counts) or a domain file or text; by default the bundled domains, by name.
    They are tried in their mapping's order, a candidate with the very same domain text first.
    Only ``task``'s domain is read, never its problem.
    """
    chosen = known_domains() if candidates is None else candidates
    text = _lines(task.domain_text)
    for name, c in chosen.items():  # the very same text: parse that candidate only (tarski takes ~0.1 s a domain)
        if _lines(_candidate_text(c)) == text:
            return _identity_match(name, task, _domain_task(c))
    known = {name: _domain_task(c) for name, c in chosen.items()}
    user = _domain_graph(task)
    for name, candidate in known.items():
        target = _domain_graph(candidate)
        if user.summary != target.summary:
            continue
        bijection = _Isomorphism(user.graph, target.graph, budget).find()
        if bijection is not None:
            return _match_from(name, task, candidate, user, target, bijection)
    return None


_EMPTY_PROBLEM = "(define (problem empty) (:domain {name}) (:objects) (:init) (:goal (and)))"


def _lines(text: str) -> str:
    """``text`` with Windows or old Mac line ends as ``\n``: a copy saved by another editor is the very same text."""
    return text.replace("\r\n", "\n").replace("\r", "\n")


def _candidate_text(candidate: Task | str | os.PathLike) -> str:
    return candidate.domain_text if isinstance(candidate, Task) else Source.from_file(candidate, "domain").text


def _domain_task(candidate: Task | str | os.PathLike) -> Task:
    """A candidate domain as a :class:`Task` (a domain file is loaded with an empty problem)."""
    if isinstance(candidate, Task):
        return candidate
    return _domain_only(Source.from_file(candidate, "domain"))


def domain_from_text(text: str, where: str = "<domain>") -> Task:
    """A domain given as PDDL text, as a candidate for :func:`match_domain` (loaded once per text)."""
    return _domain_only(Source.from_text(text, "domain", name=where))


def _domain_only(source: Source) -> Task:
    """The domain of ``source`` loaded with an empty problem, once per (name, text)."""

    def load() -> Task:
        name, _ = declared_name(source, "domain")
        empty = Source.from_text(_EMPTY_PROBLEM.format(name=name or "unnamed"), "problem")
        return task_from_sources(source, empty)

    return _CANDIDATES.get((source.name, source.text), load)


def _identity_match(name: str, task: Task, known: Task) -> DomainMatch:
    def same(symbols: Mapping[str, Sequence]) -> dict[str, SymbolMap]:
        return {s: SymbolMap(s, tuple(range(len(args)))) for s, args in symbols.items()}

    graph = _domain_graph(known)
    relevant = {t: t for t in graph.type_ids}
    return DomainMatch(
        domain=name,
        predicates=same(task.predicates),
        actions=same({a.name: a.parameters for a in task.actions}),
        types=_type_map(task, relevant, graph.single_type),
        constants={c: c for c in task.domain_constants},
        canonical=known,
    )


def _match_from(
    name: str, task: Task, known: Task, user: _DomainGraph, target: _DomainGraph, bijection: list[int]
) -> DomainMatch:
    relevant = {t: target.element_name[bijection[e]] for t, e in user.type_ids.items()}
    return DomainMatch(
        domain=name,
        predicates=_symbol_maps(user.predicates, target.predicates, target, bijection),
        actions=_symbol_maps(user.actions, target.actions, target, bijection),
        types=_type_map(task, relevant, target.single_type),
        constants={c: target.element_name[bijection[e]] for c, e in user.constant_ids.items()},
        canonical=known,
    )


def _symbol_maps(
    symbols: Mapping[str, _Symbol], images: Mapping[str, _Symbol], target: _DomainGraph, bijection: list[int]
) -> dict[str, SymbolMap]:
    """Each user symbol's image and argument order, read off the bijection of its element and slots."""
    result = {}
    for name, (element, slots) in symbols.items():
        image = target.element_name[bijection[element]]
        _, target_slots = images[image]
        position = {bijection[slot]: i for i, slot in enumerate(slots)}
        result[name] = SymbolMap(image, tuple(position[slot] for slot in target_slots))
    return result


def _type_map(task: Task, relevant: Mapping[str, str], default: str) -> dict[str, str]:
    """Every type of ``task`` to a known type: that of its nearest ancestor in ``relevant``, else ``default``."""
    return {t: next((relevant[a] for a in task.ancestors(t) if a in relevant), default) for t in task.type_parents}


# --- domains as labelled hypergraphs -------------------------------------------------------------


class _Graph:
    """Labelled elements and labelled facts (tuples of elements, each element in a role)."""

    def __init__(self) -> None:
        self.labels: list[str] = []
        self.names: list[str] = []  # only a preference when the search must choose
        self.facts: dict[tuple[str, tuple[int, ...]], None] = {}  # an ordered set

    def add(self, label: str, name: str = "") -> int:
        self.labels.append(label)
        self.names.append(name)
        return len(self.labels) - 1

    def fact(self, label: str, *elements: int) -> None:
        self.facts[(label, elements)] = None

    @cached_property
    def incidence(self) -> list[list[tuple[int, int]]]:
        """For each element, the (fact index, role) of every fact it is in."""
        result: list[list[tuple[int, int]]] = [[] for _ in self.labels]
        for index, (_, elements) in enumerate(self.facts):
            for role, element in enumerate(elements):
                result[element].append((index, role))
        return result

    @cached_property
    def _coded_facts(self) -> list[tuple[int, tuple[int, ...]]]:
        return [(_code(label), elements) for label, elements in self.facts]

    @cached_property
    def stable(self) -> list[int]:
        """The stable colouring from the labels alone."""
        return self.refine([_code(label) for label in self.labels])

    def refine(self, colors: Sequence[int]) -> list[int]:
        """Colour refinement from ``colors`` to the stable colouring.

        An element's new colour hashes its colour and the multiset of (fact label, its role, the
        colours in the fact) over its facts. Only integers are hashed, and Python hashes those
        the same in every process, so colours are deterministic, comparable between graphs, and
        equal for elements that correspond under an isomorphism, whatever order they were added in.
        """
        current = list(colors)
        classes = len(set(current))
        while True:
            fact_codes = [hash((label, *[current[e] for e in elements])) for label, elements in self._coded_facts]
            current = [
                hash((current[e], *sorted(fact_codes[f] + role for f, role in facts)))
                for e, facts in enumerate(self.incidence)
            ]
            if len(set(current)) == classes:
                return current
            classes = len(set(current))


def _code(label: str) -> int:
    """A label as an integer that is the same in every process (``hash`` of a string is not)."""
    return zlib.crc32(label.encode())


def _individualize(colors: Sequence[int], element: int) -> list[int]:
    """``colors`` with ``element`` alone in a new class just before its old one."""
    return [2 * c + (e != element) for e, c in enumerate(colors)]


def _target_cell(colors: Sequence[int]) -> int | None:
    """The colour of the smallest class with more than one element (lowest colour on ties), or ``None``."""
    sizes = Counter(colors)
    cells = [(size, color) for color, size in sizes.items() if size > 1]
    return min(cells)[1] if cells else None


class _GiveUp(Exception):
    pass


class _Isomorphism:
    """Bijections between two graphs that map elements to elements of the same label and facts onto facts.

    Where the search must choose, an element of the second graph with the same name as the
    chosen one is tried first, so two domains with the same names are matched name to name.
    """

    def __init__(self, first: _Graph, second: _Graph, budget: int) -> None:
        self.first, self.second = first, second
        self.budget = budget

    def find(self) -> list[int] | None:
        """One bijection, or ``None`` (none exists, or none was found within the budget)."""
        start = self._start()
        try:
            return None if start is None else self._search(*start)
        except _GiveUp:
            return None

    def find_all(self, focus: Sequence[int]) -> list[list[int]]:
        """One bijection for each distinct image of the ``focus`` elements (those found within the budget)."""
        found: list[list[int]] = []
        start = self._start()
        try:
            if start is not None:
                found.extend(self._branches(*start, focus))
        except _GiveUp:
            pass
        return found

    def _start(self) -> tuple[list[int], list[int]] | None:
        """The stable colourings of both graphs, or ``None`` when they already tell the graphs apart."""
        g1, g2 = self.first, self.second
        if len(g1.labels) != len(g2.labels) or len(g1.facts) != len(g2.facts):
            return None
        if Counter(g1.stable) != Counter(g2.stable):
            return None
        return g1.stable, g2.stable

    def _refined(self, colors1: list[int], colors2: list[int]) -> tuple[list[int], list[int]] | None:
        self.budget -= 1
        if self.budget < 0:
            raise _GiveUp
        colors1, colors2 = self.first.refine(colors1), self.second.refine(colors2)
        return (colors1, colors2) if Counter(colors1) == Counter(colors2) else None

    def _candidates(self, colors1: list[int], colors2: list[int], chosen: int) -> list[int]:
        """The elements of the second graph ``chosen`` may go to: its colour's, the same name first."""
        name = self.first.names[chosen]
        candidates = [e for e, c in enumerate(colors2) if c == colors1[chosen]]
        return sorted(candidates, key=lambda e: self.second.names[e] != name)  # stable: by index next

    def _search(self, colors1: list[int], colors2: list[int]) -> list[int] | None:
        refined = self._refined(colors1, colors2)
        if refined is None:
            return None
        colors1, colors2 = refined
        cell = _target_cell(colors1)
        if cell is None:
            return self._leaf(colors1, colors2)
        chosen = colors1.index(cell)
        for other in self._candidates(colors1, colors2, chosen):
            found = self._search(_individualize(colors1, chosen), _individualize(colors2, other))
            if found is not None:
                return found
        return None

    def _branches(self, colors1: list[int], colors2: list[int], focus: Sequence[int]) -> Iterator[list[int]]:
        refined = self._refined(colors1, colors2)
        if refined is None:
            return
        colors1, colors2 = refined
        sizes = Counter(colors1)
        chosen = next((e for e in focus if sizes[colors1[e]] > 1), None)
        if chosen is None:
            found = self._search(colors1, colors2)
            if found is not None:
                yield found
            return
        for other in self._candidates(colors1, colors2, chosen):
            yield from self._branches(_individualize(colors1, chosen), _individualize(colors2, other), focus)

    def _leaf(self, colors1: list[int], colors2: list[int]) -> list[int] | None:
        """The bijection a discrete colouring defines, if it maps the facts exactly."""
        by_color = {c: e for e, c in enumerate(colors2)}
        bijection = [by_color[c] for c in colors1]
        mapped = {(label, tuple(bijection[e] for e in elements)) for label, elements in self.first.facts}
        return bijection if mapped == set(self.second.facts) else None


def _formulas_of(schema: ActionSchema) -> Iterator[Formula]:
    yield schema.precondition
    for group in schema.effects:
        yield group.condition


def _subformulas(formula: Formula) -> Iterator[Formula]:
    yield formula
    if isinstance(formula, Not):
        yield from _subformulas(formula.arg)
    elif isinstance(formula, (And, Or)):
        for part in formula.parts:
            yield from _subformulas(part)
    elif isinstance(formula, Quantified):
        yield from _subformulas(formula.body)


def signature_types(task: Task) -> frozenset[str]:
    """The types a domain's signatures use: predicate arguments, parameters, quantified variables, constants."""
    types = {t for args in task.predicates.values() for t in args}
    types |= {task.objects.get(c, "object") for c in task.domain_constants}
    for schema in task.actions:
        types |= {t for _, t in schema.parameters}
        types |= {t for group in schema.effects for _, t in group.variables}
        for formula in _formulas_of(schema):
            types |= {t for f in _subformulas(formula) if isinstance(f, Quantified) for _, t in f.variables}
    return frozenset(types)


def _flattened(formula: And | Or) -> Iterator[Formula]:
    """The parts of ``formula``, with nested connectives of the same kind opened."""
    for part in formula.parts:
        if type(part) is type(formula):
            yield from _flattened(part)
        else:
            yield part


_Symbol = tuple[int, tuple[int, ...]]  # a predicate's or action's element and those of its arguments, in order


class _DomainGraph:
    """One domain as a :class:`_Graph`, with the elements of its named symbols.

    A domain whose signatures use one type (or none) is encoded without types, so an untyped
    domain and the same domain typed with ``- object`` or one user type give the same graph.
    """

    def __init__(self, task: Task) -> None:
        self.task = task
        self.graph = _Graph()
        relevant = signature_types(task)
        self.typed = len(relevant) > 1
        self.single_type = "object" if self.typed or not relevant else next(iter(relevant))
        self.type_ids: dict[str, int] = {}
        self.constant_ids: dict[str, int] = {}
        self.predicates: dict[str, _Symbol] = {}  # name -> (element, its positions)
        self.actions: dict[str, _Symbol] = {}  # name -> (element, its parameters)
        self._nodes: dict[tuple, int] = {}
        if self.typed:
            self._types(task, relevant)
        for constant in sorted(task.domain_constants):
            self.constant_ids[constant] = self.graph.add("constant", constant)
            self._typed(self.constant_ids[constant], task.objects.get(constant, "object"))
        for name, args in task.predicates.items():
            self._predicate(name, args)
        for schema in task.actions:
            self._action(schema)

    @cached_property
    def element_name(self) -> dict[int, str]:
        """The name of each type, constant, predicate and action element."""
        symbols = [*self.predicates.items(), *self.actions.items()]
        return {
            **{e: n for n, e in [*self.type_ids.items(), *self.constant_ids.items()]},
            **{e: n for n, (e, _) in symbols},
        }

    @cached_property
    def symmetries(self) -> list[DomainMatch]:
        """The domain's automorphisms, one for each way it permutes predicates, their arguments, types
        and constants (the identity first): joint_bar's ``angle-before`` read backwards, with
        ``increase`` and ``decrease`` swapped, is joint_bar again."""
        focus = [*self.type_ids.values(), *self.constant_ids.values()]
        focus += [e for element, positions in self.predicates.values() for e in (element, *positions)]
        found = _Isomorphism(self.graph, self.graph, SEARCH_BUDGET).find_all(focus)
        return [_match_from("", self.task, self.task, self, self, bijection) for bijection in found]

    @cached_property
    def summary(self) -> tuple:
        """Cheap invariants two matching domains share: arities, parameter counts, sizes."""
        return (
            sorted(len(p) for _, p in self.predicates.values()),
            sorted(len(p) for _, p in self.actions.values()),
            len(self.type_ids),
            len(self.constant_ids),
            len(self.graph.labels),
        )

    def _types(self, task: Task, relevant: frozenset[str]) -> None:
        for t in sorted(relevant):
            self.type_ids[t] = self.graph.add("type", t)
        for t in relevant:
            for parent in relevant:
                if t != parent and task.is_subtype(t, parent):
                    self.graph.fact("below", self.type_ids[t], self.type_ids[parent])

    def _typed(self, element: int, type_name: str) -> None:
        if self.typed:
            self.graph.fact("type-of", element, self.type_ids[type_name])

    def _predicate(self, name: str, args: tuple[str, ...]) -> None:
        element = self.graph.add("predicate", name)
        positions = tuple(self.graph.add("position", str(i)) for i in range(len(args)))
        for position, type_name in zip(positions, args):
            self.graph.fact("position", element, position)
            self._typed(position, type_name)
        self.predicates[name] = (element, positions)

    def _variable(self, name: str, type_name: str) -> int:
        element = self.graph.add("variable", name)
        self._typed(element, type_name)
        return element

    def _action(self, schema: ActionSchema) -> None:
        action = self.graph.add("action", schema.name)
        scope = {name: self._variable(name, t) for name, t in schema.parameters}
        for name, _ in schema.parameters:
            self.graph.fact("parameter", action, scope[name])
        self.actions[schema.name] = (action, tuple(scope[name] for name, _ in schema.parameters))
        self.graph.fact("precondition", action, self._formula(schema.precondition, scope))
        for group in schema.effects:
            effect = self.graph.add("effect")
            self.graph.fact("effect", action, effect)
            inner = self._bind(effect, group.variables, scope)
            if group.condition != TRUE:
                self.graph.fact("when", effect, self._formula(group.condition, inner))
            for atom in group.adds:
                self.graph.fact("add", effect, self._formula(atom, inner))
            for atom in group.deletes:
                self.graph.fact("delete", effect, self._formula(atom, inner))

    def _bind(self, binder: int, variables: tuple[tuple[str, str], ...], scope: dict[str, int]) -> dict[str, int]:
        inner = dict(scope)
        for name, type_name in variables:
            inner[name] = self._variable(name, type_name)
            self.graph.fact("binds", binder, inner[name])
        return inner

    def _term(self, term: str, scope: Mapping[str, int]) -> int:
        if term in scope:
            return scope[term]
        if term in self.constant_ids:
            return self.constant_ids[term]
        raise ValueError(f"'{term}' is neither a variable in scope nor a constant of the domain")

    def _node(self, key: tuple, label: str, edges: Iterable[tuple]) -> int:
        """The formula node of ``key``, made once (equal subformulas share a node, so duplicates vanish)."""
        node = self._nodes.get(key)
        if node is None:
            node = self._nodes[key] = self.graph.add(label)
            for edge_label, *targets in edges:
                self.graph.fact(edge_label, node, *targets)
        return node

    def _formula(self, formula: Formula, scope: Mapping[str, int]) -> int:
        if isinstance(formula, Atom):
            element, positions = self.predicates[formula.predicate]
            args = frozenset((p, self._term(a, scope)) for p, a in zip(positions, formula.args))
            edges = [("predicate", element), *(("argument", p, t) for p, t in args)]
            return self._node(("atom", element, args), "atom", edges)
        if isinstance(formula, Equals):
            terms = frozenset((self._term(formula.left, scope), self._term(formula.right, scope)))
            return self._node(("=", terms), "=", [("term", t) for t in terms])
        if isinstance(formula, Not):
            child = self._formula(formula.arg, scope)
            return self._node(("not", child), "not", [("part", child)])
        if isinstance(formula, (And, Or)):
            kind = "and" if isinstance(formula, And) else "or"
            parts = frozenset(self._formula(p, scope) for p in _flattened(formula))
            if len(parts) == 1:
                return next(iter(parts))
            return self._node((kind, parts), kind, [("part", p) for p in parts])
        node = self.graph.add(formula.kind)  # a quantifier binds fresh variables: never shared
        self.graph.fact("part", node, self._formula(formula.body, self._bind(node, formula.variables, scope)))
        return node


class _Cache:
    """A small least-recently-used map, safe to share between threads (the server matches from several)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._items: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key, make: Callable):
        """The value of ``key``, made by ``make()`` (outside the lock) when it is not here."""
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        value = make()
        with self._lock:
            value = self._items.setdefault(key, value)
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return value


_GRAPHS = _Cache(32)  # domain text -> _DomainGraph
_CANDIDATES = _Cache(32)  # (file name, domain text) -> the candidate loaded with an empty problem


def _domain_graph(task: Task) -> _DomainGraph:
    """The graph of ``task``'s domain, built once per domain text."""
    return _GRAPHS.get(task.domain_text, lambda: _DomainGraph(task))


# --- canonical problems ----------------------------------------------------------------------------


def canonical_task(task: Task, match: DomainMatch) -> tuple[Task, Renaming]:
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
    """
    _check_fits(task, match)
    variants = [_composed(match, symmetry) for symmetry in _domain_graph(match.canonical).symmetries]
    best = min((_CanonicalProblem.of(task, variant) for variant in variants), key=lambda p: p.key)
    known = match.canonical
    problem = dataclasses.replace(
        known, problem_name=task.problem_name or "problem", objects=best.declared, init=best.init, goal=best.goal
    )
    task = parse_task(known.domain_text, write_problem(problem), domain_file=known.domain_file or "<domain>")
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
    def of(cls, task: Task, match: DomainMatch) -> _CanonicalProblem:
        init = frozenset(_atom_to_canonical(atom, match) for atom in task.init)
        goal = _formula_to_canonical(task.goal, match, lambda term: term)
        objects = {**match.constants, **canonical_object_names(task, match, init, goal)}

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
        parts = {format_formula(p): p for p in map(_sorted_formula, _flattened(formula))}
        return type(formula)(tuple(parts[k] for k in sorted(parts)))
    if isinstance(formula, Not):
        return Not(_sorted_formula(formula.arg))
    if isinstance(formula, Quantified):
        return Quantified(formula.kind, formula.variables, _sorted_formula(formula.body))
    return formula


def canonical_object_names(task: Task, match: DomainMatch, init: Iterable[GroundAtom], goal: Formula) -> dict[str, str]:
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
    """
    objects = _usable_objects(task)
    rank = _structural_rank(task, match, objects, init, goal)
    prefixes = _prefixes(task, match, objects, init)
    static = match.canonical.static_predicates
    relations = [atom[1:] for atom in init if len(atom) == 3 and atom[0] in static]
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
            order = sorted(members, key=lambda o: (_relation_key(o, names, init, static), rank[o]))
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


def _relation_key(obj: str, names: Mapping[str, str], init: Iterable[GroundAtom], static: Collection[str]) -> tuple:
    """How ``obj`` relates by static binary facts to objects already named: (predicate, position, their index)."""
    key = []
    for atom in init:
        if len(atom) == 3 and atom[0] in static and obj in atom[1:]:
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
    task: Task, match: DomainMatch, objects: list[str], init: Iterable[GroundAtom], goal: Formula
) -> dict[str, int]:
    """A total order of ``objects`` by colour refinement of the problem graph, individualising ties."""
    graph, elements = _problem_graph(task, match, objects, init, goal)
    colors = graph.stable
    while (cell := _target_cell([colors[elements[o]] for o in objects])) is not None:
        chosen = next(elements[o] for o in objects if colors[elements[o]] == cell)
        colors = graph.refine(_individualize(colors, chosen))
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
    remaining = set(members)
    order = []
    while remaining:
        ready = [m for m in remaining if waiting[m] == 0]
        node = min(ready or remaining, key=rank.__getitem__)
        order.append(node)
        remaining.remove(node)
        for y in successors[node]:
            waiting[y] -= 1
    return order


def _problem_graph(
    task: Task, match: DomainMatch, objects: list[str], init: Iterable[GroundAtom], goal: Formula
) -> tuple[_Graph, dict[str, int]]:
    """Objects (labelled by known type), constants (by known name), init and goal facts (by known predicate)."""
    graph = _Graph()
    elements = {o: graph.add(f"object {match.types[task.objects[o]]}") for o in objects}
    elements.update({c: graph.add(f"constant {match.constants[c]}") for c in task.domain_constants})
    for atom in init:
        graph.fact(f"init {atom[0]}", *(elements[a] for a in atom[1:]))
    for path, atom in _goal_atoms(goal, ""):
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
    if _domain_graph(match.canonical).typed:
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
