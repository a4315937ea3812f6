"""Load a PDDL domain and problem with tarski and compile them into one ``Task`` (a ``Domain`` plus a problem).

Files and text are separate entry points: :func:`load_task` reads files,
:func:`parse_task` reads text; nothing is guessed from the string. The ``Task``
is plain data (strings, tuples, frozen dataclasses of :mod:`gideon_cd.pddl.logic`):
the simulator, validator, generator and decoders use it and never see tarski objects.
Loading errors of every kind become :class:`~gideon_cd.errors.PDDLError` with a
file, line and column.
"""

from __future__ import annotations

import logging
import os
import re
import threading
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from functools import cached_property

import tarski
from tarski import errors as tarski_errors
from tarski.fstrips import AddEffect, DelEffect, UniversalEffect
from tarski.io import PDDLReader
from tarski.io._fstrips.reader import UnsupportedLanguageFeature
from tarski.syntax import Atom as TAtom
from tarski.syntax import (
    CompoundFormula,
    CompoundTerm,
    Connective,
    Contradiction,
    QuantifiedFormula,
    Quantifier,
    Tautology,
)
from tarski.syntax.builtins import BuiltinFunctionSymbol, BuiltinPredicateSymbol

from gideon_cd.errors import PDDLError
from gideon_cd.pddl.costs import TOTAL_COST, Number, as_number
from gideon_cd.pddl.logic import (
    FALSE,
    TRUE,
    And,
    Atom,
    EffectGroup,
    Equals,
    Formula,
    GroundAction,
    GroundAtom,
    Not,
    Or,
    Quantified,
)
from gideon_cd.pddl.problem_reader import ProblemParts, read_problem
from gideon_cd.pddl.sized_cache import DOMAIN_CACHE_BYTES, SizedCache
from gideon_cd.pddl.source import Source, check_requirements, declared_name


@dataclass(frozen=True)
class ActionSchema:
    """A lifted action: typed parameters, a precondition and flattened effects.

    ``cost`` is what its ``(increase (total-cost) X)`` effect adds (:mod:`gideon_cd.pddl.costs`): a number, a
    function term (an :class:`Atom` whose predicate is the function); without a cost effect ``0`` in a domain
    that declares ``total-cost`` (tarski's reading), else ``None``.
    """

    name: str
    parameters: tuple[tuple[str, str], ...]
    precondition: Formula
    effects: tuple[EffectGroup, ...]
    cost: Number | Atom | None = None

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.parameters)


@dataclass(frozen=True, eq=False)
class Domain:
    """A compiled domain: the problem-independent half of a :class:`Task`, compiled once per domain text.

    ``type_parents`` maps each type to its parent (``object`` to ``None``),
    ``constants`` each domain constant to its type, ``predicates`` each predicate
    to its argument types; ``text`` is the PDDL it was compiled from; ``functions``
    maps each declared numeric function (``total-cost``, ``road-length``) to its argument types.
    """

    name: str
    type_parents: dict[str, str | None]
    constants: dict[str, str]
    predicates: dict[str, tuple[str, ...]]
    actions: tuple[ActionSchema, ...]
    text: str = field(default="", repr=False)
    functions: dict[str, tuple[str, ...]] = field(default_factory=dict)

    @cached_property
    def action_by_name(self) -> dict[str, ActionSchema]:
        return {a.name: a for a in self.actions}

    @cached_property
    def constant_names(self) -> frozenset[str]:
        return frozenset(self.constants)

    @cached_property
    def static_predicates(self) -> frozenset[str]:
        """Predicates no action changes (they are facts of the problem, never of a plan)."""
        changed = {
            atom.predicate for schema in self.actions for group in schema.effects for atom in group.adds + group.deletes
        }
        return frozenset(self.predicates) - changed

    @cached_property
    def reserved(self) -> frozenset[str]:
        """Names a problem's object may not take (tarski refuses them)."""
        return frozenset(self.type_parents) | frozenset(self.predicates) | frozenset(self.functions)

    @cached_property
    def has_action_costs(self) -> bool:
        """Whether the domain declares ``total-cost``, which its actions' cost effects increase (an action
        without one then costs 0, as in Fast Downward)."""
        return TOTAL_COST in self.functions or any(schema.cost is not None for schema in self.actions)


@dataclass(frozen=True, eq=False)
class Task:
    """A compiled planning task: one :class:`Domain` and one problem (its objects, init and goal).

    ``objects`` maps every object, the domain's constants included, to its type.
    The domain's parts are also readable from the task (``task.actions``,
    ``task.predicates``...), as every caller of the simulator does. ``numeric`` holds
    the functions' values of the ``:init`` (``("road-length", "l1", "l2") -> 17``) and
    ``minimize_cost`` whether the problem's metric is ``(:metric minimize (total-cost))``.
    """

    domain: Domain
    problem_name: str
    objects: dict[str, str]
    init: frozenset[GroundAtom]
    goal: Formula
    problem_text: str = field(repr=False)
    domain_file: str = ""
    problem_file: str = ""
    numeric: dict[GroundAtom, Number] = field(default_factory=dict)
    minimize_cost: bool = False

    @property
    def domain_name(self) -> str:
        return self.domain.name

    @property
    def domain_text(self) -> str:
        return self.domain.text

    @property
    def type_parents(self) -> dict[str, str | None]:
        return self.domain.type_parents

    @property
    def domain_constants(self) -> frozenset[str]:
        return self.domain.constant_names

    @property
    def predicates(self) -> dict[str, tuple[str, ...]]:
        return self.domain.predicates

    @property
    def actions(self) -> tuple[ActionSchema, ...]:
        return self.domain.actions

    @property
    def action_by_name(self) -> dict[str, ActionSchema]:
        return self.domain.action_by_name

    @property
    def static_predicates(self) -> frozenset[str]:
        """Predicates no action changes (they are facts of the problem, never of a plan)."""
        return self.domain.static_predicates

    def ancestors(self, type_name: str) -> list[str]:
        """``type_name`` and every type above it."""
        chain: list[str] = []
        current: str | None = type_name
        while current is not None and current not in chain:
            chain.append(current)
            current = self.type_parents.get(current)
        return chain

    def is_subtype(self, child: str, parent: str) -> bool:
        return parent == "object" or parent in self.ancestors(child)

    @cached_property
    def objects_by_type(self) -> dict[str, tuple[str, ...]]:
        """Objects of each type (subtypes included), in declaration order."""
        result: dict[str, list[str]] = {t: [] for t in self.type_parents}
        result.setdefault("object", [])
        for obj, typ in self.objects.items():
            for ancestor in {*self.ancestors(typ), "object"}:
                result.setdefault(ancestor, []).append(obj)
        return {t: tuple(objs) for t, objs in result.items()}

    def objects_of(self, type_name: str) -> tuple[str, ...]:
        return self.objects_by_type.get(type_name, ())

    @property
    def action_costs(self) -> bool:
        """Whether actions cost what their cost effects say: the domain has them and the problem's metric
        minimizes ``(total-cost)``, as Fast Downward counts them; else every action costs 1."""
        return self.minimize_cost and self.domain.has_action_costs

    def action_cost(self, action: GroundAction) -> Number:
        """What ``action`` (of a known schema, with its arity) costs: 1 without :attr:`action_costs`, else its
        cost effect's number or function value (0 without a cost effect). A function term the ``:init`` gives
        no value raises :class:`PDDLError` naming the problem file."""
        if not self.action_costs:
            return 1
        schema = self.action_by_name[action.name]
        cost = schema.cost
        if not isinstance(cost, Atom):
            return 0 if cost is None else cost
        term = cost.ground(dict(zip(schema.parameter_names, action.args)))
        value = self.numeric.get(term)
        if value is None:
            raise PDDLError(
                f"the cost of {action} is undefined: the :init gives ({' '.join(term)}) no value",
                file=self.problem_file or None,
            )
        return value

    def plan_cost(self, actions: Iterable[GroundAction]) -> Number:
        """The sum of :meth:`action_cost` over ``actions`` (their number, without :attr:`action_costs`)."""
        return sum(self.action_cost(action) for action in actions)


_DOMAIN_CACHE: SizedCache[str, Domain] = SizedCache(DOMAIN_CACHE_BYTES)  # domain text -> Domain (thread-safe)
DOMAIN_BYTES_PER_CHAR = 16  # a parsed domain holds about 8-14 bytes for each character of its text


def load_task(domain: str | os.PathLike, problem: str | os.PathLike, *, cache: bool = True) -> Task:
    """Load the domain and problem *files* at these paths into a :class:`Task`.

    Errors are :class:`~gideon_cd.errors.PDDLError` naming the file, line and
    column. PDDL given as text goes to :func:`parse_task` instead. ``cache``: see
    :func:`task_from_sources`.
    """
    return task_from_sources(Source.from_file(domain, "domain"), Source.from_file(problem, "problem"), cache=cache)


def parse_task(
    domain: str,
    problem: str,
    *,
    domain_file: str = "<domain>",
    problem_file: str = "<problem>",
    cache: bool = True,
) -> Task:
    """Parse domain and problem PDDL *text* into a :class:`Task`.

    ``domain_file`` and ``problem_file`` are the names errors (and the task) report
    the texts under. Files go to :func:`load_task` instead.
    """
    return task_from_sources(
        Source.from_text(domain, "domain", domain_file), Source.from_text(problem, "problem", problem_file), cache=cache
    )


def task_from_sources(domain_src: Source, problem_src: Source, *, cache: bool = True) -> Task:
    """Compile a read domain and problem (:meth:`Source.from_file` or :meth:`Source.from_text`) into a Task.

    A domain is parsed by tarski once per distinct text and cached; a problem
    over a cached domain is read by :func:`~gideon_cd.pddl.problem_reader.read_problem`
    when it can, else by tarski (which also reports every error precisely).
    ``cache=False`` parses both with tarski and leaves the cache alone.
    """
    domain = _DOMAIN_CACHE.get(domain_src.text) if cache else None
    if domain is None:
        check_requirements(domain_src)  # a cached domain passed this check when it was compiled
    check_requirements(problem_src)
    parts = None
    if domain is not None:
        parts = read_problem(problem_src, domain)
    if parts is None:
        domain, parts = _parse_with_tarski(domain_src, problem_src)
        if cache:
            _DOMAIN_CACHE.put(domain_src.text, domain, DOMAIN_BYTES_PER_CHAR * len(domain_src.text))
    _warn_domain_mismatch(domain.name, problem_src)
    problem_name, _ = declared_name(problem_src, "problem")
    return Task(
        domain=domain,
        problem_name=problem_name or "",
        objects=parts.objects,
        init=parts.init,
        goal=parts.goal,
        problem_text=problem_src.text,
        domain_file=domain_src.name,
        problem_file=problem_src.name,
        numeric=parts.numeric,
        minimize_cost=parts.minimize_cost,
    )


class _BelowError(logging.Filter):
    """Drops tarski's own records below ERROR (it logs a domain-name mismatch we warn about ourselves).

    tarski logs through the root logger (``logging.warning(...)``), so the filter
    sits there and matches records by the file they come from: nothing else is touched.
    """

    def __init__(self, package_dir: str) -> None:
        super().__init__()
        self.package_dir = package_dir

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= logging.ERROR or not record.pathname.startswith(self.package_dir)


_TARSKI_FILTER = _BelowError(os.path.dirname(tarski.__file__) + os.sep)
_FILTER_LOCK = threading.Lock()


def _silence_tarski() -> None:
    """Install :class:`_BelowError` once (idempotent; never changes a logger's level)."""
    with _FILTER_LOCK:
        for logger in (logging.getLogger(), logging.getLogger("tarski")):
            logger.addFilter(_TARSKI_FILTER)  # a no-op when it is there already


def _parse(parse, source: Source, reader: PDDLReader):
    """Run one tarski parse on lower-cased text (PDDL ignores case) and translate its errors."""
    _silence_tarski()
    try:
        return parse(source.text.lower())
    except UnsupportedLanguageFeature as exc:
        if "either" in str(exc):
            raise source.error("'either' types are not supported", source.find_token("either")) from None
        raise source.error(f"not supported: {exc}") from None
    except tarski_errors.SyntacticError as exc:
        raise _located(exc, source, reader) from None
    except tarski_errors.TarskiError as exc:
        raise source.error(str(exc)) from None
    except RecursionError:
        raise source.error("nesting too deep to parse") from None


_LINE_COL = re.compile(r"line (\d+):(\d+)\s*(.*)", re.S)


def _located(exc: Exception, source: Source, reader: PDDLReader) -> PDDLError:
    """A PDDLError at the place the tarski error is about."""
    message = str(exc)
    match = _LINE_COL.match(message)
    if match:
        return PDDLError(
            f"syntax error: {match.group(3).strip()}",
            file=source.name,
            line=int(match.group(1)),
            column=int(match.group(2)) + 1,
        )
    if isinstance(exc, tarski_errors.UndefinedElement):
        name = exc.args[0] if exc.args else message
        name = str(getattr(exc, "name", name))
        kind = {
            tarski_errors.UndefinedPredicate: "predicate",
            tarski_errors.UndefinedConstant: "object",
            tarski_errors.UndefinedSort: "type",
        }.get(type(exc), "name")
        offset = source.find_token(name)
        if kind == "name" and offset is not None and source.is_type_position(offset):
            kind = "type"
        return source.error(f"undeclared {kind} '{name}'", offset)
    if isinstance(exc, tarski_errors.ArityMismatch):
        return _arity_error(exc, source)
    if isinstance(exc, tarski_errors.SortMismatch):
        return _sort_error(exc, source, reader)
    return source.error(message)


def _arity_error(exc: Exception, source: Source) -> PDDLError:
    match = re.search(r"element (\S+)/(\d+)", str(exc))
    if not match:
        return source.error(str(exc))
    name, arity = match.group(1), int(match.group(2))
    for tokens, offset in source.lists():
        declaration = any(t.startswith((":", "-")) for t in tokens)
        if tokens and tokens[0] == name and len(tokens) - 1 != arity and not declaration:
            return source.error(f"'{name}' takes {arity} argument(s), got {len(tokens) - 1}", offset)
    return source.error(f"wrong number of arguments for '{name}' (it takes {arity})", source.find_token(name))


def _sort_error(exc: Exception, source: Source, reader: PDDLReader) -> PDDLError:
    match = re.search(r'element (\S+)\. Expected sort was "Sort\((\S+)\)", element has sort "Sort\((\S+)\)"', str(exc))
    if not match:
        return source.error(str(exc))
    element, expected, actual = match.groups()
    language = reader.problem.language
    for tokens, offset in source.lists():
        if element in tokens[1:] and language.has_predicate(tokens[0]):
            sorts = [s.name for s in language.get_predicate(tokens[0]).sort]
            for position, token in enumerate(tokens[1:]):
                if token == element and position < len(sorts) and sorts[position] == expected:
                    return source.error(
                        f"'{element}' is of type {actual}, but argument {position + 1} of '{tokens[0]}' "
                        f"must be of type {expected}",
                        offset,
                    )
    return source.error(f"'{element}' is of type {actual}, expected {expected}", source.find_token(element))


def _warn_domain_mismatch(domain_name: str | None, problem_src: Source) -> None:
    referenced, offset = declared_name(problem_src, ":domain")
    if domain_name and referenced and domain_name != referenced:
        line, column = problem_src.position(offset or 0)
        warnings.warn(
            f"{problem_src.name}:{line}:{column}: problem declares (:domain {referenced}) "
            f"but the domain is named {domain_name}; using {domain_name}",
            stacklevel=3,
        )


# --- compiling tarski objects into gideon_cd.pddl.logic -------------------------------------------


def _term(term) -> str:
    return str(term.symbol).lower()


def _formula(f) -> Formula:
    if isinstance(f, Tautology):
        return TRUE
    if isinstance(f, Contradiction):
        return FALSE
    if isinstance(f, TAtom):
        return _atom(f)
    if isinstance(f, CompoundFormula):
        return _compound(f)
    if isinstance(f, QuantifiedFormula):
        kind = "exists" if f.quantifier == Quantifier.Exists else "forall"
        variables = tuple((_term(v), v.sort.name) for v in f.variables)
        return Quantified(kind, variables, _formula(f.formula))
    raise PDDLError(f"unsupported formula {f}")


def _atom(f: TAtom) -> Formula:
    symbol = f.predicate.symbol
    if symbol == BuiltinPredicateSymbol.EQ:
        return Equals(_term(f.subterms[0]), _term(f.subterms[1]))
    if symbol == BuiltinPredicateSymbol.NE:
        return Not(Equals(_term(f.subterms[0]), _term(f.subterms[1])))
    if isinstance(symbol, BuiltinPredicateSymbol):
        raise PDDLError(f"numeric comparison {f} is not supported (requirement :numeric-fluents)")
    return Atom(str(symbol).lower(), tuple(_term(t) for t in f.subterms))


def _compound(f: CompoundFormula) -> Formula:
    parts = tuple(_formula(s) for s in f.subformulas)
    if f.connective == Connective.Not:
        return Not(parts[0])
    if f.connective == Connective.And:
        return And(parts)
    if f.connective == Connective.Or:
        return Or(parts)
    if f.connective == Connective.Implies:
        return Or((Not(parts[0]), parts[1]))
    raise PDDLError(f"unsupported connective {f.connective}")


def _effect_groups(effects, variables=(), condition: Formula = TRUE) -> list[EffectGroup]:
    """Flatten tarski effects into groups sharing their quantified variables and condition.

    Sibling ``forall``/``when`` effects with the same variables and condition make one group,
    so a domain is compiled alike however its writer split them (UP's PDDLWriter writes one
    ``forall`` per literal).
    """
    groups: dict[tuple, tuple[list[Atom], list[Atom]]] = {}
    order: list[tuple] = []
    nested: list[EffectGroup] = []
    for effect in effects:
        if isinstance(effect, UniversalEffect):
            inner_vars = variables + tuple((_term(v), v.sort.name) for v in effect.variables)
            nested.extend(_effect_groups(effect.effects, inner_vars, condition))
            continue
        if not isinstance(effect, (AddEffect, DelEffect)):
            raise PDDLError(f"effect {effect} is not supported (only add, delete, when and forall effects)")
        cond = _formula(effect.condition)
        full = condition if cond == TRUE else (cond if condition == TRUE else And((condition, cond)))
        key = (variables, full)
        if key not in groups:
            groups[key] = ([], [])
            order.append(key)
        groups[key][0 if isinstance(effect, AddEffect) else 1].append(_formula(effect.atom))
    result = [EffectGroup(k[0], k[1], tuple(groups[k][0]), tuple(groups[k][1])) for k in order]
    merged: dict[tuple, EffectGroup] = {}
    for group in result + nested:
        key = (group.variables, group.condition)
        seen = merged.get(key)
        merged[key] = (
            group if seen is None else replace(seen, adds=seen.adds + group.adds, deletes=seen.deletes + group.deletes)
        )
    return list(merged.values())


def _parse_with_tarski(domain_src: Source, problem_src: Source) -> tuple[Domain, ProblemParts]:
    reader = PDDLReader(raise_on_error=True, strict_with_requirements=False)
    _parse(reader.parse_domain_string, domain_src, reader)
    compiled = _compile_domain(reader.problem, domain_src)
    tproblem = _parse(reader.parse_instance_string, problem_src, reader)
    return compiled, _compile_problem(tproblem)


_BUILTIN_SORTS = {"object", "Real", "Integer", "Natural", "Boolean", "number"}


def _compile_domain(problem, domain_src: Source) -> Domain:
    language = problem.language
    type_parents: dict[str, str | None] = {"object": None}
    for sort in language.sorts:
        if sort.name in _BUILTIN_SORTS:
            continue
        parent = language.immediate_parent.get(sort)
        type_parents[sort.name.lower()] = parent.name.lower() if parent is not None else "object"
    constants = {str(c.symbol).lower(): c.sort.name.lower() for c in language.constants()}
    predicates = {
        str(p.symbol).lower(): tuple(s.name.lower() for s in p.sort)
        for p in language.predicates
        if not isinstance(p.symbol, BuiltinPredicateSymbol)
    }
    actions = []
    for action in problem.actions.values():
        params = tuple((_term(v), v.sort.name.lower()) for v in action.parameters.vars())
        actions.append(
            ActionSchema(
                name=str(action.name).lower(),
                parameters=params,
                precondition=_formula(action.precondition),
                effects=tuple(_effect_groups(action.effects)),
                cost=None if action.cost is None else _cost(action.cost.addend),
            )
        )
    functions = {
        str(f.symbol).lower(): tuple(s.name.lower() for s in f.domain)
        for f in language.functions
        if not isinstance(f.symbol, BuiltinFunctionSymbol) and f.codomain.name == "number"
    }
    domain_name, _ = declared_name(domain_src, "domain")
    name = domain_name or str(problem.domain_name or "")
    return Domain(name, type_parents, constants, predicates, tuple(actions), domain_src.text, functions)


def _cost(addend) -> Number | Atom:
    """An action's cost (what its ``(increase (total-cost) X)`` adds): a number or a function term."""
    if isinstance(addend, CompoundTerm):
        return Atom(str(addend.symbol.symbol).lower(), tuple(_term(t) for t in addend.subterms))
    return as_number(addend.symbol)


def _compile_problem(problem) -> ProblemParts:
    objects = {str(c.symbol).lower(): c.sort.name.lower() for c in problem.language.constants()}
    facts = problem.init.as_atoms()
    init = frozenset(
        (str(a.predicate.symbol).lower(), *(_term(t) for t in a.subterms)) for a in facts if isinstance(a, TAtom)
    )
    numeric = {
        (str(term.symbol.symbol).lower(), *(_term(t) for t in term.subterms)): as_number(value.symbol)
        for term, value in (fact for fact in facts if isinstance(fact, tuple))
    }
    metric = problem.plan_metric
    target = getattr(getattr(metric, "opt_expression", None), "symbol", None)  # (total-cost): checked before tarski
    minimize = metric is not None and metric.opt_type.value == "minimize" and getattr(target, "name", "") == TOTAL_COST
    return ProblemParts(objects, init, _formula(problem.goal), numeric, minimize)
