"""How a user's copy of a known domain maps onto it: the records :func:`gideon_cd.pddl.matching.match_domain`
and :func:`gideon_cd.pddl.canonical.canonical_task` return.

A :class:`DomainMatch` maps every user predicate and action (with its argument order), type and
constant to the known domain's; a :class:`Renaming` adds one problem's objects, and maps plans
between the canonical task and the user's names.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cached_property

from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.task import Task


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
