"""States: immutable sets of ground atoms, and the one way to build a task's state from given atoms.

:func:`state_from_atoms` is what every "plan from this state" entry point uses
(``gideon_cd.plan(initial_state=...)`` and ``POST /v1/plan {"state": ...}``),
so the same atoms always give the same :class:`State`.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING

from gideon_cd.errors import GideonError
from gideon_cd.pddl.logic import GroundAtom, format_atom

if TYPE_CHECKING:
    from gideon_cd.pddl.task import Task


class State(frozenset):
    """An immutable, hashable set of ground atoms (tuples ``(predicate, *args)``).

    ``frozenset`` caches its hash, so states are cheap to hash and compare; the
    per-predicate index the successor generator needs is built once per state.
    """

    __slots__ = ("_index", "_by_argument")

    def index(self) -> dict[str, list[GroundAtom]]:
        """The atoms of each predicate, in sorted order."""
        try:
            return self._index
        except AttributeError:
            index: dict[str, list[GroundAtom]] = {}
            for atom in sorted(self):
                index.setdefault(atom[0], []).append(atom)
            self._index = index
            return index

    def matching(self, predicate: str, position: int, value: str) -> list[GroundAtom]:
        """The atoms of ``predicate`` whose argument ``position`` (1-based) is ``value``; built lazily."""
        try:
            tables = self._by_argument
        except AttributeError:
            tables = self._by_argument = {}
        table = tables.get((predicate, position))
        if table is None:
            table = tables[(predicate, position)] = {}
            for atom in self.index().get(predicate, ()):
                table.setdefault(atom[position], []).append(atom)
        return table.get(value, [])

    def __repr__(self) -> str:
        return "State({" + ", ".join(format_atom(a) for a in sorted(self)) + "})"


class GrowingAtoms:
    """A set of ground atoms that only grows, with :class:`State`'s lookups (``index``, ``matching``, ``in``)
    kept up to date as atoms are added, so a :class:`~gideon_cd.pddl.query.Query` joins against it.

    For the grounding fixpoint (:mod:`gideon_cd.planners.relaxed`), whose reached atoms grow each
    round: a fresh :class:`State` a round re-sorted and re-indexed every atom (at 200 blocks, one
    round per block of the tallest tower). Atoms keep the order they were added in, not sorted order.
    Add nothing while a query over it is being iterated.
    """

    __slots__ = ("_atoms", "_index", "_by_argument")

    def __init__(self, atoms: Iterable[GroundAtom] = ()) -> None:
        self._atoms: set[GroundAtom] = set()
        self._index: dict[str, list[GroundAtom]] = {}
        self._by_argument: dict[str, dict[int, dict[str, list[GroundAtom]]]] = {}
        self.update(atoms)

    def update(self, atoms: Iterable[GroundAtom]) -> None:
        """Add ``atoms`` (those already here are skipped), and to every lookup table built so far."""
        have, index, tables = self._atoms, self._index, self._by_argument
        for atom in atoms:
            if atom in have:
                continue
            have.add(atom)
            index.setdefault(atom[0], []).append(atom)
            for position, table in tables.get(atom[0], {}).items():
                table.setdefault(atom[position], []).append(atom)

    def __contains__(self, atom: object) -> bool:
        return atom in self._atoms

    def __len__(self) -> int:
        return len(self._atoms)

    def __iter__(self):
        return iter(self._atoms)

    def index(self) -> dict[str, list[GroundAtom]]:
        """The atoms of each predicate, in the order they were added."""
        return self._index

    def matching(self, predicate: str, position: int, value: str) -> list[GroundAtom]:
        """The atoms of ``predicate`` whose argument ``position`` (1-based) is ``value``; tables built lazily."""
        tables = self._by_argument.setdefault(predicate, {})
        table = tables.get(position)
        if table is None:
            table = tables[position] = {}
            for atom in self._index.get(predicate, ()):
                table.setdefault(atom[position], []).append(atom)
        return table.get(value, [])


def parse_atom(item: GroundAtom | Iterable[str] | str) -> GroundAtom:
    """A ground atom from a tuple or from text such as ``"(in-centre joint1)"`` (parentheses optional).

    Names are lower-cased (PDDL ignores case); raises ``ValueError`` for text that is not one atom.
    """
    if not isinstance(item, str):
        atom = tuple(str(part).lower() for part in item)
    else:
        text = item.strip()
        if text.startswith("(") and text.endswith(")"):
            text = text[1:-1]
        if "(" in text or ")" in text:
            raise ValueError("expected one ground atom such as '(pred obj ...)'")
        atom = tuple(text.lower().split())
    if not atom:
        raise ValueError("expected one ground atom such as '(pred obj ...)', got nothing")
    return atom


def state_from_atoms(task: Task, atoms: Iterable[GroundAtom | str], *, where: str = "state") -> State:
    """The state of ``task`` in which the given fluent facts hold.

    Meaning: ``atoms`` are the changeable (fluent) facts that hold now, given as
    tuples or ``"(pred obj ...)"`` text; every fluent fact not given is false.
    Static facts (of predicates no action changes, such as connectivity) cannot
    have changed since the problem was written, so they always come from the
    problem's init, whether or not they are given; a static fact given
    explicitly must be one of the init's, else it is an error. So a full state
    (e.g. one the simulator produced) gives itself back.

    Errors are :class:`GideonError` with the JSON path ``{where}[i]`` of the bad atom.
    """
    static = task.static_predicates
    state: set[GroundAtom] = {atom for atom in task.init if atom[0] in static}
    for i, item in enumerate(atoms):
        atom = _checked_atom(task, item, f"{where}[{i}]")
        if atom[0] in static and atom not in state:
            raise GideonError(
                f"{format_atom(atom)} is a static fact (no action changes '{atom[0]}') that the problem's "
                "init does not have; static facts always come from the problem",
                json_path=f"{where}[{i}]",
            )
        state.add(atom)
    return State(state)


def _checked_atom(task: Task, item: GroundAtom | str, path: str) -> GroundAtom:
    """``item`` as a ground atom of a declared predicate over declared objects of the right types."""
    try:
        atom = parse_atom(item)
    except ValueError as exc:
        raise GideonError(f"not a ground atom: {item!r} ({exc})", json_path=path) from None
    name, args = atom[0], atom[1:]
    types = task.predicates.get(name)
    if types is None:
        raise GideonError(f"unknown predicate '{name}' in {item!r}", json_path=path)
    if len(args) != len(types):
        raise GideonError(f"'{name}' takes {len(types)} argument(s), got {len(args)} in {item!r}", json_path=path)
    for position, (arg, typ) in enumerate(zip(args, types), 1):
        if arg not in task.objects:
            raise GideonError(f"unknown object '{arg}' (argument {position} of {item!r})", json_path=path)
        if not task.is_subtype(task.objects[arg], typ):
            raise GideonError(
                f"argument {position} of '{name}' must be of type {typ}: '{arg}' is a {task.objects[arg]}",
                json_path=path,
            )
    return atom
