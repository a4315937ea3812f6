"""Action costs (PDDL's ``:action-costs``), the one numeric part of PDDL the package reads, and the check that
refuses every other numeric construct at once.

A domain that declares ``:action-costs`` may declare numeric functions (``(:functions (total-cost) - number
(road-length ?a ?b - location) - number)``), and each action may have one effect ``(increase (total-cost) X)``
where ``X`` is a non-negative number or a function term over the action's parameters and constants. A problem
gives the functions' values in its ``:init`` (``(= (road-length l1 l2) 17)``) and may ask to ``(:metric minimize
(total-cost))``. Nothing else changes a function, so the values are constants of the problem: a cost effect
changes no atom, and the simulator and planners see the same states and steps as without it. An action's cost
is :meth:`gideon_cd.pddl.task.Task.action_cost`; as in Fast Downward, costs count under that metric only, and
every action costs 1 otherwise (and in a domain without cost effects).

:func:`check_numeric` walks the text before tarski reads it and refuses, naming the file, line and column,
numeric fluents (other functions increased, ``decrease``/``assign``/``scale-*``, comparisons, function terms in
atoms), object fluents, conditional or quantified cost effects and any other metric.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, Union

from gideon_cd.errors import UnsupportedRequirementError

if TYPE_CHECKING:
    from gideon_cd.pddl.source import Source

Number = Union[int, float]
TOTAL_COST = "total-cost"
NUMERIC_EFFECTS = frozenset({"decrease", "assign", "scale-up", "scale-down"})
COMPARISONS = frozenset({"<", ">", "<=", ">="})
ARITHMETIC = frozenset({"+", "-", "*", "/"})
_NUMBER = re.compile(r"\d+(\.\d+)?\Z")
_CONNECTIVES = frozenset({"and", "or", "not", "imply"})
_REFUSED = {
    **dict.fromkeys(COMPARISONS, "the numeric comparison ({head} ...) is not supported (requirement :numeric-fluents)"),
    **dict.fromkeys(
        NUMERIC_EFFECTS,
        "the numeric effect ({head} ...) is not supported (requirement :numeric-fluents); of numeric effects only "
        "(increase (total-cost) ...) of :action-costs is",
    ),
    "preference": "preferences are not supported (requirement :preferences)",
}
_FACT_HEADS = frozenset({*_REFUSED, *_CONNECTIVES, "at", "=", "exists", "forall", "when", "increase"})
_TRIGGERS = frozenset({*_REFUSED, "increase", "=", ":functions", ":metric"})


def as_number(value: float | str) -> Number:
    """A PDDL number as an ``int`` where it is integral (``17``, ``17.0``), else a ``float``."""
    number = float(value)
    return int(number) if number.is_integer() else number


def read_number(token: str) -> Number | None:
    """A non-negative PDDL number token (``17``, ``2.5``) as a number, else ``None``."""
    return as_number(token) if _NUMBER.match(token) else None


class Node:
    """A parenthesised list of the text: its items (token texts and lists) and the offset of its ``(``.

    A plain class with slots and plain strings for tokens: every problem is walked before it is read, and
    this keeps the walk a small share of a load."""

    __slots__ = ("items", "offset")

    def __init__(self, items: list[str | Node], offset: int) -> None:
        self.items = items
        self.offset = offset

    @property
    def head(self) -> str | None:
        first = self.items[0] if self.items else None
        return first if isinstance(first, str) else None

    def flat(self) -> bool:
        """Whether every item is a token (no nested list)."""
        return all(isinstance(item, str) for item in self.items)


def read_tree(source: Source) -> Node | None:
    """The text's first top-level list, or ``None`` where the parentheses do not balance (tarski reports that)."""
    stack: list[Node] = []
    for text, offset in source.tokens():
        if text == "(":
            stack.append(Node([], offset))
        elif text == ")":
            if not stack:
                return None
            node = stack.pop()
            if not stack:
                return node
            stack[-1].items.append(node)
        elif stack:
            stack[-1].items.append(text)
    return None


def check_numeric(source: Source) -> None:
    """Refuse every numeric construct of ``source`` but action costs, naming its place (see the module docstring).

    Text without a numeric word or a number (most problems) is not walked: tarski refuses what is left (a
    function term where the domain declares no function).
    """
    tokens = source.tokens()
    if _TRIGGERS.isdisjoint(token for token, _ in tokens) and not any(token[0].isdigit() for token, _ in tokens):
        return
    tree = read_tree(source)
    if tree is None or tree.head != "define":
        return
    checker = _Checker(source)
    for section in tree.items[2:]:
        if isinstance(section, Node):
            checker.section(section)


class _Checker:
    def __init__(self, source: Source) -> None:
        self.source = source

    def refuse(self, node: Node, message: str) -> None:
        raise self.source.error(message, node.offset, UnsupportedRequirementError)

    def section(self, node: Node) -> None:
        head = node.head
        if head == ":functions":
            self.functions(node)
        elif head == ":action":
            self.action(node)
        elif head == ":init":
            for fact in node.items[1:]:
                self.fact(fact)
        elif head == ":goal":
            for goal in node.items[1:]:
                self.formula(goal, effect=False, nested=False)
        elif head == ":metric" and [_text(i) for i in node.items[1:]] != ["minimize", [TOTAL_COST]]:
            self.refuse(node, "only the metric (:metric minimize (total-cost)) is supported (:action-costs)")

    def functions(self, node: Node) -> None:
        """Each declared function is of type number (``- number``, or no type: number is the default)."""
        items = node.items[1:]
        function = None
        for i, item in enumerate(items):
            if isinstance(item, Node):
                function = item
            elif item.startswith("-") and function is not None:
                typ = item[1:] or (_text(items[i + 1]) if i + 1 < len(items) else "")
                if typ != "number":
                    self.refuse(
                        function,
                        f"the function '{function.head}' of type {typ} is not supported (requirement "
                        ":object-fluents); action costs are functions of type number",
                    )

    def action(self, node: Node) -> None:
        items = node.items
        costs: list[Node] = []
        for keyword, value in zip(items, items[1:]):
            if keyword in (":precondition", ":effect"):
                self.formula(value, effect=keyword == ":effect", nested=False, costs=costs)
        if len(costs) > 1:
            self.refuse(costs[1], "an action may have one (increase (total-cost) ...) effect (:action-costs)")

    def formula(self, node: str | Node, effect: bool, nested: bool, costs: list[Node] | None = None) -> None:
        """Check a precondition, goal or effect (``nested``: inside an effect's ``when`` or ``forall``)."""
        if not isinstance(node, Node) or not node.items:
            return
        head = node.head
        if head in _CONNECTIVES or head in ("exists", "forall", "when"):
            inner = nested or (effect and head in ("forall", "when"))
            start = 2 if head in ("exists", "forall") else 1
            for part in node.items[start:]:
                self.formula(part, effect, inner, costs)
        elif head in _REFUSED:
            self.refuse(node, _REFUSED[head].format(head=head))
        elif head == "increase":
            self.cost(node, effect, nested)
            if costs is not None:
                costs.append(node)
        elif not node.flat():
            self.refuse(node, f"a function term in ({head} ...) is not supported (requirement :numeric-fluents)")

    def cost(self, node: Node, effect: bool, nested: bool) -> None:
        items = node.items
        target = _text(items[1]) if len(items) > 1 else None
        if target != [TOTAL_COST]:
            self.refuse(
                node,
                "only (total-cost) may be increased (:action-costs); increasing any other function needs "
                "the requirement :numeric-fluents, which is not supported",
            )
        if not effect or nested:
            where = "a precondition" if not effect else "a when or forall effect"
            self.refuse(node, f"a cost effect in {where} is not supported (:action-costs takes it at the top)")
        amount = _text(items[2]) if len(items) == 3 else None
        number = isinstance(amount, str) and read_number(amount) is not None
        term = isinstance(amount, list) and bool(amount) and amount[0] not in ARITHMETIC | {TOTAL_COST}
        if not (number or term):
            self.refuse(
                node,
                "the cost in (increase (total-cost) ...) must be a non-negative number or a function term "
                "such as (road-length ?from ?to) (:action-costs)",
            )

    def fact(self, node: str | Node) -> None:
        """An init fact: an atom, or ``(= (function object...) number)``."""
        if not isinstance(node, Node):
            return
        items = node.items
        if node.head not in _FACT_HEADS and node.flat():
            return  # an atom of objects: the most common fact by far
        if node.head == "at" and len(items) == 3 and isinstance(items[1], str) and read_number(items[1]) is not None:
            self.refuse(node, "timed initial literals are not supported (requirement :timed-initial-literals)")
        if node.head != "=" or len(items) != 3 or not isinstance(items[1], Node):
            self.formula(node, effect=False, nested=False)  # an atom, or (= a b) between objects
        elif not items[1].items or not items[1].flat():
            self.refuse(node, "a function's value is given for a term of objects, as (= (road-length l1 l2) 17)")
        elif not isinstance(items[2], str) or read_number(items[2]) is None:
            self.refuse(
                node,
                f"the value of ({' '.join(items[1].items)}) must be a non-negative number (:action-costs; numeric "
                "fluents are not supported)",
            )


def _text(item: str | Node) -> str | list:
    """A token's text, or a list's items as texts (nested lists as lists)."""
    return item if isinstance(item, str) else [_text(i) for i in item.items]
