"""Plan text: parse any of the accepted spellings (``grammars/plan.lark``), write the canonical one.

The canonical form is one lower-case ``(name arg1 ... argn)`` per line, each line
ending in a newline; it is what the dataset stores, what the model writes and
what the constrained decoder allows.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache

from lark import Lark, Token, Transformer
from lark.exceptions import UnexpectedCharacters, UnexpectedEOF, UnexpectedInput

from gideon_cd.errors import PlanSyntaxError
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.source import read_file_bytes
from gideon_cd.resources import grammar_path


@dataclass(frozen=True)
class PlanStep:
    """One parsed step: the action and the line and column it was written at."""

    action: GroundAction
    line: int
    column: int


@dataclass(frozen=True)
class ParsedPlan:
    steps: tuple[PlanStep, ...]
    declared_cost: float | None = None

    @property
    def actions(self) -> list[GroundAction]:
        return [s.action for s in self.steps]


class _ToPlan(Transformer):
    def step(self, children):
        name = next(c for c in children if isinstance(c, Token) and c.type == "NAME")
        args = tuple(c for c in children if isinstance(c, str) and not isinstance(c, Token))
        return PlanStep(GroundAction(name.lower(), args), name.line, name.column - 1)

    def argument(self, children):
        return str(children[0]).lower()

    def start(self, children):
        steps = tuple(c for c in children if isinstance(c, PlanStep))
        costs = [c for c in children if isinstance(c, Token) and c.type == "COST"]
        cost = float(re.search(r"[0-9]+(\.[0-9]+)?", costs[-1]).group()) if costs else None
        return ParsedPlan(steps, cost)


@lru_cache(maxsize=1)
def _parser() -> Lark:
    return Lark(grammar_path("plan.lark").read_text(), parser="lalr", maybe_placeholders=False)


def read_plan(path: str | os.PathLike) -> ParsedPlan:
    """Read and parse the plan *file* at ``path`` (plan text goes to :func:`parse_plan`).

    A missing, binary or non-UTF-8 file raises :class:`PlanSyntaxError` naming the file.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"a plan path must be a str or os.PathLike, not {type(path).__name__}")
    data = read_file_bytes(path, "plan", PlanSyntaxError, text_reader="parse_plan")
    if b"\x00" in data:
        raise PlanSyntaxError("plan is a binary file, not text", file=str(path))
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise PlanSyntaxError("plan is not UTF-8 text", file=str(path)) from None
    return parse_plan(text, str(path))


# A line-by-line reading of the same grammar, for speed (lark's lexer dominates validation time).
# Any line it does not recognise sends the whole text to lark, which also reports the error.
_WS = r"[ \t\f]*"
_NAME_RE = r"[A-Za-z][A-Za-z0-9_\-]*"
_STEP_LINE = re.compile(
    rf"{_WS}(?:[0-9]+(?:\.[0-9]+)?{_WS}:{_WS})?\({_WS}(?P<name>{_NAME_RE})(?P<args>(?:[ \t\f]+{_NAME_RE})*){_WS}\)"
    rf"{_WS}(?:\[[0-9]+(?:\.[0-9]+)?\]{_WS})?(?P<comment>;.*)?\Z"
)
_COST_LINE = re.compile(r"[ \t\f]*;[ \t]*cost[ \t]*=[ \t]*(?P<cost>[0-9]+(?:\.[0-9]+)?)", re.I)
_EMPTY_LINE = re.compile(rf"{_WS}\Z")
_COMMENT_LINE = re.compile(rf"{_WS};")


def _parse_lines(text: str) -> ParsedPlan | None:
    """The plan, or ``None`` when a line needs lark (an error, or something unusual)."""
    steps: list[PlanStep] = []
    cost = None
    for number, line in enumerate(text.split("\n"), 1):
        if line.endswith("\r"):
            line = line[:-1]
        match = _STEP_LINE.match(line)
        if match:
            comment = match.group("comment")
            if comment and _COST_LINE.match(comment):
                return None  # lark reads a cost here as a token a step may not be followed by
            action = GroundAction(match.group("name").lower(), tuple(match.group("args").lower().split()))
            steps.append(PlanStep(action, number, match.start("name")))
        elif _EMPTY_LINE.match(line):
            continue
        elif _COMMENT_LINE.match(line):
            cost_match = _COST_LINE.match(line)
            if cost_match:
                cost = float(cost_match.group("cost"))
        else:
            return None
    return ParsedPlan(tuple(steps), cost)


def parse_plan(text: str, name: str = "<plan>") -> ParsedPlan:
    """Parse plan *text* into steps; malformed text raises :class:`PlanSyntaxError` at its place in ``name``.

    Plan files go to :func:`read_plan`.
    """
    if not isinstance(text, str):
        raise TypeError(f"plan text must be a str, not {type(text).__name__} (files go to read_plan)")
    fast = _parse_lines(text)
    if fast is not None:
        return fast
    return parse_plan_with_lark(text, name)


def parse_plan_with_lark(text: str, name: str = "<plan>") -> ParsedPlan:
    """:func:`parse_plan` by the grammar ``grammars/plan.lark`` alone (the definition; slower)."""
    if not text.endswith("\n"):
        text += "\n"
    try:
        return _ToPlan().transform(_parser().parse(text))
    except UnexpectedInput as exc:
        if isinstance(exc, UnexpectedCharacters):
            what = f"unexpected character {text[exc.pos_in_stream]!r}"
        elif isinstance(exc, UnexpectedEOF):
            what = "unexpected end of plan"
        else:
            token = getattr(exc, "token", None)
            what = f"unexpected {str(token)!r}" if token is not None else "unexpected input"
            if token is not None and str(token).strip() == "":
                what = "unexpected end of line (is a ')' missing?)"
        raise PlanSyntaxError(
            f"not a plan: {what}; expected one '(action arg ...)' per line", file=name, line=exc.line, column=exc.column
        ) from None


def format_plan(actions: Iterable[GroundAction | str]) -> str:
    """The canonical text of a plan: one ``(name args)`` per line, lower case, newline-terminated."""
    return "".join(f"{str(a).lower()}\n" for a in actions)
