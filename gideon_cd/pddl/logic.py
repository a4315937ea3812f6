"""The small first-order language the simulator works with.

Formulas and effects are frozen dataclasses over plain strings: a term is either
a variable (``"?x"``) or an object name, and a ground atom is a tuple
``(predicate, arg1, ..., argn)``. Keeping this independent of tarski makes the
simulator fast and lets the rest of the package never see parser objects;
:class:`GroundAction` lives here too, so plan text can be parsed without tarski.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Union

GroundAtom = tuple[str, ...]
Binding = Mapping[str, str]


def name_index(name: str) -> tuple[str, int | None]:
    """A name as its stem and trailing index: ``obj12`` is ``("obj", 12)``, ``room`` is ``("room", None)``.

    Canonical object names are a stem and an index (:func:`gideon_cd.pddl.matching.canonical_object_names`);
    prompts order facts by it and the from-scratch tokenizer gives indexed names headroom by it.
    """
    stem = name.rstrip("0123456789")
    return (stem, int(name[len(stem) :])) if stem != name else (name, None)


def is_variable(term: str) -> bool:
    return term.startswith("?")


@dataclass(frozen=True)
class Atom:
    predicate: str
    args: tuple[str, ...]

    def ground(self, binding: Binding) -> GroundAtom:
        return (self.predicate, *(binding.get(a, a) for a in self.args))

    def variables(self) -> frozenset[str]:
        return frozenset(a for a in self.args if is_variable(a))


@dataclass(frozen=True)
class Equals:
    left: str
    right: str


@dataclass(frozen=True)
class Not:
    arg: Formula


@dataclass(frozen=True)
class And:
    parts: tuple[Formula, ...]


@dataclass(frozen=True)
class Or:
    parts: tuple[Formula, ...]


@dataclass(frozen=True)
class Quantified:
    """``exists`` or ``forall`` over typed variables ``((name, type), ...)``."""

    kind: str
    variables: tuple[tuple[str, str], ...]
    body: Formula


Formula = Union[Atom, Equals, Not, And, Or, Quantified]
TRUE: Formula = And(())
FALSE: Formula = Or(())


@dataclass(frozen=True)
class EffectGroup:
    """Literals added and deleted for every binding of ``variables`` under which ``condition`` holds.

    An unconditional effect has no variables and the condition ``TRUE``; a nested
    ``forall``/``when`` is flattened into its accumulated variables and condition.
    """

    variables: tuple[tuple[str, str], ...]
    condition: Formula
    adds: tuple[Atom, ...]
    deletes: tuple[Atom, ...]


def free_variables(formula: Formula) -> frozenset[str]:
    """Variables of ``formula`` not bound by a quantifier inside it."""
    if isinstance(formula, Atom):
        return formula.variables()
    if isinstance(formula, Equals):
        return frozenset(t for t in (formula.left, formula.right) if is_variable(t))
    if isinstance(formula, Not):
        return free_variables(formula.arg)
    if isinstance(formula, (And, Or)):
        return frozenset().union(*(free_variables(p) for p in formula.parts))
    bound = {name for name, _ in formula.variables}
    return free_variables(formula.body) - bound


def subformulas(formula: Formula) -> Iterator[Formula]:
    """``formula`` and every formula inside it, outermost first (a quantifier's body too)."""
    yield formula
    if isinstance(formula, Not):
        yield from subformulas(formula.arg)
    elif isinstance(formula, (And, Or)):
        for part in formula.parts:
            yield from subformulas(part)
    elif isinstance(formula, Quantified):
        yield from subformulas(formula.body)


def conjuncts(formula: Formula) -> list[Formula]:
    """The top-level conjuncts of ``formula`` (nested ``and`` flattened)."""
    if isinstance(formula, And):
        return [c for part in formula.parts for c in conjuncts(part)]
    return [formula]


@dataclass(frozen=True, order=True)
class GroundAction:
    """An action schema applied to objects; ``str()`` is the canonical ``(name arg1 ... argn)``."""

    name: str
    args: tuple[str, ...]

    def __str__(self) -> str:
        return "(" + " ".join((self.name, *self.args)) + ")"


def format_atom(atom: GroundAtom) -> str:
    return "(" + " ".join(atom) + ")"


def format_formula(formula: Formula, binding: Binding | None = None) -> str:
    """PDDL text of ``formula`` with the variables of ``binding`` replaced by objects."""
    b = binding or {}
    if isinstance(formula, Atom):
        return format_atom(formula.ground(b) if b else (formula.predicate, *formula.args))
    if isinstance(formula, Equals):
        return f"(= {b.get(formula.left, formula.left)} {b.get(formula.right, formula.right)})"
    if isinstance(formula, Not):
        return f"(not {format_formula(formula.arg, b)})"
    if isinstance(formula, (And, Or)):
        word = "and" if isinstance(formula, And) else "or"
        return f"({word} " + " ".join(format_formula(p, b) for p in formula.parts) + ")"
    params = " ".join(f"{name} - {typ}" for name, typ in formula.variables)
    return f"({formula.kind} ({params}) {format_formula(formula.body, b)})"
