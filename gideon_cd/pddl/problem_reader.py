"""A fast reader for PDDL problems over a domain that tarski has already compiled.

tarski's ANTLR parser takes about 13 ms per joint-bar problem, which caps
validation at well under 100 plans/s. Problems are simple (objects, ground
init atoms, a goal formula), so :func:`read_problem` parses them directly from
the tokens of :class:`~gideon_cd.pddl.source.Source` into the same Task fields
tarski would give. It is deliberately conservative: on anything unusual
(an unknown name, a wrong arity or type, a section it does not know, a name
clash) it returns ``None`` and the caller parses with tarski, which reports the
precise error. ``tests/pddl/test_task.py`` checks both paths give equal tasks.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from gideon_cd.pddl.costs import TOTAL_COST, Number, read_number
from gideon_cd.pddl.logic import TRUE, And, Atom, Equals, Formula, GroundAtom, Not, Or, Quantified
from gideon_cd.pddl.source import Source

if TYPE_CHECKING:
    from gideon_cd.pddl.task import Domain

_NAME = re.compile(r"[a-z][a-z0-9_\-]*\Z")
# Words tarski's grammar treats as keywords: an object of that name goes to tarski (which refuses it).
KEYWORDS = frozenset(
    "define domain problem and or not imply exists forall when either object number int float at over start end "
    "all increase decrease assign scale-up scale-down minimize maximize total-time preference always sometime "
    "within at-most-once sometime-after sometime-before always-within hold-during hold-after at-end is-violated "
    "max min sin cos sqrt tan acos asin atan exp abs bounds condition constants constraint constraints derived "
    "event functions goal metric objects parameters predicates requirements stage terminal types".split()
)
_VARIABLE = re.compile(r"\?[a-z][a-z0-9_\-]*\Z")
SExpr = list  # nested lists of tokens (str)


class _Fallback(Exception):
    """The problem uses something this reader does not handle; let tarski parse it."""


@dataclass(frozen=True)
class ProblemParts:
    """What a problem adds to its domain: objects (constants included), init and goal; the functions'
    values of the init and whether the metric minimizes ``(total-cost)`` (:mod:`gideon_cd.pddl.costs`)."""

    objects: dict[str, str]
    init: frozenset[GroundAtom]
    goal: Formula
    numeric: dict[GroundAtom, Number] = field(default_factory=dict)
    minimize_cost: bool = False


def _tree(source: Source) -> SExpr:
    stack: list[list] = [[]]
    for token, _ in source.tokens():
        if token == "(":
            stack.append([])
        elif token == ")":
            if len(stack) == 1:
                raise _Fallback
            done = stack.pop()
            stack[-1].append(done)
        else:
            stack[-1].append(token)
    if len(stack) != 1 or len(stack[0]) != 1 or not isinstance(stack[0][0], list):
        raise _Fallback
    return stack[0][0]


def _typed_list(items: list, pattern: re.Pattern, types: Mapping[str, str | None]) -> list[tuple[str, str]]:
    """``a b - t c`` (also ``a -t``) as [(name, type)]; untyped trailing names first, as tarski orders them."""
    typed: list[tuple[str, str]] = []
    pending: list[str] = []
    i = 0
    while i < len(items):
        item = items[i]
        if not isinstance(item, str):
            raise _Fallback
        if item.startswith("-"):
            typ = item[1:] if len(item) > 1 else (items[i + 1] if i + 1 < len(items) else None)
            i += 1 if len(item) > 1 else 2
            if not isinstance(typ, str) or typ not in types or not pending:
                raise _Fallback
            typed.extend((name, typ) for name in pending)
            pending = []
            continue
        if not pattern.match(item):
            raise _Fallback
        pending.append(item)
        i += 1
    return [(name, "object") for name in pending] + typed


class _Reader:
    def __init__(self, domain: Domain) -> None:
        self.type_parents = domain.type_parents
        self.predicates = domain.predicates
        self.functions = domain.functions
        self.objects = dict(domain.constants)
        self.reserved = domain.reserved

    def is_subtype(self, child: str, parent: str) -> bool:
        current: str | None = child
        seen = 0
        while current is not None and seen < 100:
            if current == parent:
                return True
            current = self.type_parents.get(current)
            seen += 1
        return parent == "object"

    def declare(self, items: list) -> None:
        for name, typ in _typed_list(items, _NAME, self.type_parents):
            if name in self.objects or name in self.reserved or name in KEYWORDS:
                raise _Fallback
            self.objects[name] = typ

    def atom(self, expr: SExpr, variables: Mapping[str, str], signatures: Mapping | None = None) -> Atom:
        """A predicate's atom (of a function's term, where ``signatures`` are the functions')."""
        if not expr or not all(isinstance(x, str) for x in expr):
            raise _Fallback
        name, args = expr[0], tuple(expr[1:])
        if name == "=" and signatures is None:
            if len(args) != 2 or any(a not in variables and a not in self.objects for a in args):
                raise _Fallback
            return Equals(args[0], args[1])
        signature = (self.predicates if signatures is None else signatures).get(name)
        if signature is None or len(signature) != len(args):
            raise _Fallback
        for arg, typ in zip(args, signature):
            actual = variables.get(arg) or self.objects.get(arg)
            if actual is None or not self.is_subtype(actual, typ):
                raise _Fallback
        return Atom(name, args)

    def value(self, fact: SExpr) -> tuple[GroundAtom, Number]:
        """A function's value in the init, ``(= (road-length l1 l2) 17)``."""
        if len(fact) != 3 or not isinstance(fact[1], list) or not isinstance(fact[2], str):
            raise _Fallback
        number = read_number(fact[2])
        if number is None:
            raise _Fallback
        return self.atom(fact[1], {}, self.functions).ground({}), number

    def formula(self, expr, variables: Mapping[str, str]) -> Formula:
        if not isinstance(expr, list) or not expr:
            raise _Fallback
        head = expr[0]
        if head == "and":
            parts = [self.formula(x, variables) for x in expr[1:]]
            return TRUE if not parts else parts[0] if len(parts) == 1 else And(tuple(parts))
        if head == "or" and len(expr) > 2:  # tarski refuses a one-part (or ...): let it say so
            return Or(tuple(self.formula(x, variables) for x in expr[1:]))
        if head == "not" and len(expr) == 2:
            return Not(self.formula(expr[1], variables))
        if head == "imply" and len(expr) == 3:
            return Or((Not(self.formula(expr[1], variables)), self.formula(expr[2], variables)))
        if head in ("exists", "forall") and len(expr) == 3 and isinstance(expr[1], list):
            bound = _typed_list(expr[1], _VARIABLE, self.type_parents)
            if not bound or any(name in variables for name, _ in bound):  # tarski refuses a rebound variable
                raise _Fallback
            inner = {**variables, **dict(bound)}
            return Quantified(head, tuple(bound), self.formula(expr[2], inner))
        if isinstance(head, str) and (head == "=" or head in self.predicates):
            return self.atom(expr, variables)
        raise _Fallback


_SECTIONS = frozenset({":domain", ":requirements", ":objects", ":init", ":goal", ":metric"})


def read_problem(source: Source, domain: Domain) -> ProblemParts | None:
    """Objects, init and goal of ``source`` over ``domain``, or ``None`` when tarski must parse it instead.

    Names an object may not take (``domain.reserved``: types, predicates, functions) go to tarski,
    which refuses them.
    """
    try:
        tree = _tree(source)
        if len(tree) < 3 or tree[0] != "define" or not isinstance(tree[1], list) or tree[1][:1] != ["problem"]:
            raise _Fallback
        reader = _Reader(domain)
        sections: dict[str, list] = {}
        for section in tree[2:]:
            if not isinstance(section, list) or not section or section[0] in sections:
                raise _Fallback
            sections[section[0]] = section[1:]
        if not set(sections) <= _SECTIONS or ":goal" not in sections or len(sections[":goal"]) != 1:
            raise _Fallback
        metric = sections.get(":metric")
        if metric not in (None, ["minimize", [TOTAL_COST]]):
            raise _Fallback
        reader.declare(sections.get(":objects", []))
        facts = sections.get(":init", [])
        if any(not isinstance(fact, list) for fact in facts):
            raise _Fallback
        init = frozenset(reader.atom(fact, {}).ground({}) for fact in facts if fact[:1] != ["="])
        numeric = dict(reader.value(fact) for fact in facts if fact[:1] == ["="])
        goal = reader.formula(sections[":goal"][0], {})
        return ProblemParts(reader.objects, init, goal, numeric, metric is not None)
    except (_Fallback, IndexError, RecursionError):
        return None
