"""Domains as labelled hypergraphs, and the bijections between two of them, by colour refinement.

Each domain is encoded (:class:`DomainGraph`) as a labelled hypergraph whose elements are the
predicates and their argument positions, the actions and their parameters, the types, the
constants and the nodes of every precondition and effect (an ``and`` node is joined to its
conjuncts, never ordered). :class:`Isomorphism` searches a bijection between two graphs that
maps every fact onto a fact, by colour refinement with individualisation, the method of
graph-isomorphism tools, on graphs of a few hundred elements. Such a bijection *is* the
renaming (:func:`match_from` reads it off as a :class:`~gideon_cd.pddl.renaming.DomainMatch`);
a domain's bijections onto itself are its symmetries. :mod:`gideon_cd.pddl.matching` matches
with them; :mod:`gideon_cd.pddl.canonical` names a problem's objects with the same refinement.
"""

from __future__ import annotations

import zlib
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping, Sequence
from functools import cached_property

from gideon_cd.pddl.budget import Budget
from gideon_cd.pddl.logic import TRUE, And, Atom, Equals, Formula, Not, Or, Quantified, subformulas
from gideon_cd.pddl.renaming import DomainMatch, SymbolMap
from gideon_cd.pddl.sized_cache import DOMAIN_CACHE_BYTES, SizedCache
from gideon_cd.pddl.task import ActionSchema, Task

SEARCH_BUDGET = 400
"""Search nodes :func:`match_domain` tries per candidate before it gives up (no match); the
bundled domains need at most a few dozen."""


class LabelledGraph:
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
        """The stable colouring from the labels alone (made once)."""
        return self.stable_colouring()

    def stable_colouring(self, budget: Budget | None = None) -> list[int]:
        """The stable colouring from the labels alone, refined under ``budget`` (see :meth:`refine`)."""
        return self.refine([_code(label) for label in self.labels], budget)

    def refine(self, colors: Sequence[int], budget: Budget | None = None) -> list[int]:
        """Colour refinement from ``colors`` to the stable colouring.

        An element's new colour hashes its colour and the multiset of (fact label, its role, the
        colours in the fact) over its facts. Only integers are hashed, and Python hashes those
        the same in every process, so colours are deterministic, comparable between graphs, and
        equal for elements that correspond under an isomorphism, whatever order they were added in.
        ``budget`` (a request's, for a problem's graph) is checked before each round, a pass over the
        whole graph: :class:`~gideon_cd.errors.WorkStopped` once it has run out.
        """
        current = list(colors)
        classes = len(set(current))
        while True:
            if budget is not None:
                budget.check("naming the problem's objects")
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


def individualize(colors: Sequence[int], element: int) -> list[int]:
    """``colors`` with ``element`` alone in a new class just before its old one."""
    return [2 * c + (e != element) for e, c in enumerate(colors)]


def target_cell(colors: Sequence[int]) -> int | None:
    """The colour of the smallest class with more than one element (lowest colour on ties), or ``None``."""
    sizes = Counter(colors)
    cells = [(size, color) for color, size in sizes.items() if size > 1]
    return min(cells)[1] if cells else None


class _GiveUp(Exception):
    pass


class Isomorphism:
    """Bijections between two graphs that map elements to elements of the same label and facts onto facts.

    Where the search must choose, an element of the second graph with the same name as the
    chosen one is tried first, so two domains with the same names are matched name to name.
    """

    def __init__(self, first: LabelledGraph, second: LabelledGraph, budget: int) -> None:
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
        cell = target_cell(colors1)
        if cell is None:
            return self._leaf(colors1, colors2)
        chosen = colors1.index(cell)
        for other in self._candidates(colors1, colors2, chosen):
            found = self._search(individualize(colors1, chosen), individualize(colors2, other))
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
            yield from self._branches(individualize(colors1, chosen), individualize(colors2, other), focus)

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


def signature_types(task: Task) -> frozenset[str]:
    """The types a domain's signatures use: predicate arguments, parameters, quantified variables, constants."""
    types = {t for args in task.predicates.values() for t in args}
    types |= {task.objects.get(c, "object") for c in task.domain_constants}
    for schema in task.actions:
        types |= {t for _, t in schema.parameters}
        types |= {t for group in schema.effects for _, t in group.variables}
        for formula in _formulas_of(schema):
            types |= {t for f in subformulas(formula) if isinstance(f, Quantified) for _, t in f.variables}
    return frozenset(types)


def flattened(formula: And | Or) -> Iterator[Formula]:
    """The parts of ``formula``, with nested connectives of the same kind opened."""
    for part in formula.parts:
        if type(part) is type(formula):
            yield from flattened(part)
        else:
            yield part


Symbol = tuple[int, tuple[int, ...]]  # a predicate's or action's element and those of its arguments, in order


class DomainGraph:
    """One domain as a :class:`LabelledGraph`, with the elements of its named symbols.

    A domain whose signatures use one type (or none) is encoded without types, so an untyped
    domain and the same domain typed with ``- object`` or one user type give the same graph.
    """

    def __init__(self, task: Task) -> None:
        self.task = task
        self.graph = LabelledGraph()
        relevant = signature_types(task)
        self.typed = len(relevant) > 1
        self.single_type = "object" if self.typed or not relevant else next(iter(relevant))
        self.type_ids: dict[str, int] = {}
        self.constant_ids: dict[str, int] = {}
        self.predicates: dict[str, Symbol] = {}  # name -> (element, its positions)
        self.actions: dict[str, Symbol] = {}  # name -> (element, its parameters)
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
        found = Isomorphism(self.graph, self.graph, SEARCH_BUDGET).find_all(focus)
        return [match_from("", self.task, self.task, self, self, bijection) for bijection in found]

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
            parts = frozenset(self._formula(p, scope) for p in flattened(formula))
            if len(parts) == 1:
                return next(iter(parts))
            return self._node((kind, parts), kind, [("part", p) for p in parts])
        node = self.graph.add(formula.kind)  # a quantifier binds fresh variables: never shared
        self.graph.fact("part", node, self._formula(formula.body, self._bind(node, formula.variables, scope)))
        return node


_GRAPHS: SizedCache[str, DomainGraph] = SizedCache(DOMAIN_CACHE_BYTES)  # domain text -> DomainGraph
GRAPH_BYTES_PER_CHAR = 32  # a domain graph holds about 20-35 bytes for each character of its domain's text


def domain_graph_of(task: Task) -> DomainGraph:
    """The graph of ``task``'s domain, built once per domain text (and kept while the cache has room)."""
    text = task.domain_text
    return _GRAPHS.get_or_make(text, lambda: DomainGraph(task), lambda _: GRAPH_BYTES_PER_CHAR * len(text))


def match_from(
    name: str, task: Task, known: Task, user: DomainGraph, target: DomainGraph, bijection: list[int]
) -> DomainMatch:
    """The match of ``task`` (graph ``user``) onto the known domain ``known`` (graph ``target``) that
    ``bijection`` (an element of ``user`` -> its image in ``target``) defines, reported as ``name``."""
    relevant = {t: target.element_name[bijection[e]] for t, e in user.type_ids.items()}
    return DomainMatch(
        domain=name,
        predicates=_symbol_maps(user.predicates, target.predicates, target, bijection),
        actions=_symbol_maps(user.actions, target.actions, target, bijection),
        types=type_map(task, relevant, target.single_type),
        constants={c: target.element_name[bijection[e]] for c, e in user.constant_ids.items()},
        canonical=known,
    )


def _symbol_maps(
    symbols: Mapping[str, Symbol], images: Mapping[str, Symbol], target: DomainGraph, bijection: list[int]
) -> dict[str, SymbolMap]:
    """Each user symbol's image and argument order, read off the bijection of its element and slots."""
    result = {}
    for name, (element, slots) in symbols.items():
        image = target.element_name[bijection[element]]
        _, target_slots = images[image]
        position = {bijection[slot]: i for i, slot in enumerate(slots)}
        result[name] = SymbolMap(image, tuple(position[slot] for slot in target_slots))
    return result


def type_map(task: Task, relevant: Mapping[str, str], default: str) -> dict[str, str]:
    """Every type of ``task`` to a known type: that of its nearest ancestor in ``relevant``, else ``default``."""
    return {t: next((relevant[a] for a in task.ancestors(t) if a in relevant), default) for t in task.type_parents}
