"""Planner names -> factories. Built-in planners register here; tests and plugins may add more."""

from __future__ import annotations

from collections.abc import Callable

from gideon_cd.errors import PlannerError
from gideon_cd.planners.base import Planner

_FACTORIES: dict[str, Callable[..., Planner]] = {}
_ALIASES: dict[str, str] = {}
DEFAULT_PLANNER = "fast-downward"


def register_planner(name: str, factory: Callable[..., Planner], aliases: tuple[str, ...] = ()) -> None:
    """Make ``get_planner(name, **options)`` call ``factory(**options)``."""
    _FACTORIES[name] = factory
    for alias in aliases:
        _ALIASES[alias] = name


def planner_names() -> list[str]:
    """Every registered planner name (available here or not), aliases excluded."""
    return sorted(_FACTORIES)


def resolve_name(name: str) -> str:
    return _ALIASES.get(name, name)


def get_planner(name: str = DEFAULT_PLANNER, **options) -> Planner:
    """A planner instance by name or alias; unknown names raise :class:`PlannerError`."""
    canonical = resolve_name(name)
    factory = _FACTORIES.get(canonical)
    if factory is None:
        known = ", ".join(planner_names() + sorted(_ALIASES))
        raise PlannerError(f"unknown planner {name!r}; choose one of {known}")
    try:
        return factory(**options)
    except TypeError as exc:
        raise PlannerError(f"bad options for planner {name!r}: {exc}") from None


def available_planners() -> list[str]:
    """The registered planners that can run on this machine (e.g. ``probe`` only with a binary)."""
    return [name for name in planner_names() if get_planner(name).available()[0]]
