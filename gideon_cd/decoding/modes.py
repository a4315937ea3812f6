"""One interface for the three decoding modes: the logits processors each mode adds to ``generate``.

- ``free``: nothing masked; the output is parsed and validated afterwards.
- ``grammar``: syntax and argument types only (:mod:`gideon_cd.decoding.grammar`).
- ``state``: every step executable, EOS only at the goal (:mod:`gideon_cd.decoding.state`).
- ``search``: no decoding at all: a best-first search scores the applicable actions with
  the model (:mod:`gideon_cd.lm.search`); it has no logits processors.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from enum import StrEnum
from typing import Any, TypedDict, Unpack

from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.simulator import Simulator, State


class Mode(StrEnum):
    """The decoding modes, from no constraint to the full one; members are their own names as strings."""

    FREE = "free"
    GRAMMAR = "grammar"
    STATE = "state"
    SEARCH = "search"


MODES: tuple[Mode, ...] = tuple(Mode)  # argparse ``choices`` and every "which modes" check
DEFAULT_MODE = Mode.STATE


def check_mode(mode: str) -> Mode:
    """``mode`` as a :class:`Mode`; anything else is a one-line :class:`~gideon_cd.errors.GideonError`."""
    from gideon_cd.errors import GideonError

    try:
        return Mode(mode)
    except ValueError:
        raise GideonError(f"unknown decoding mode {mode!r}; choose one of {', '.join(MODES)}") from None


class TreeOptions(TypedDict, total=False):
    """What the state constraint passes on to its :class:`~gideon_cd.decoding.plan_tree.PlanTree`, by keyword."""

    max_steps: int  # actions at most
    stop_at_goal: bool  # the plan ends at the first state where the goal holds
    avoid_loops: bool  # no action back to a state already visited
    visited_states: Sequence[State]  # states reached before the tree's root (a stepwise plan's earlier steps)
    preferred_actions: Collection[GroundAction] | None  # the first action's pruning: these where one is allowed


_TREE_KEYWORDS = {  # TreeOptions key -> PlanTree's keyword
    "max_steps": "max_steps",
    "stop_at_goal": "stop_at_goal",
    "avoid_loops": "avoid_loops",
    "visited_states": "visited",
    "preferred_actions": "preferred",
}


def plan_tree_keywords(caller: str, options: dict[str, Any]) -> dict[str, Any]:
    """``options`` (a :class:`TreeOptions`) as PlanTree's keyword arguments; any other key is a ``TypeError``,
    as Python's own for ``caller``."""
    unknown = sorted(set(options) - set(_TREE_KEYWORDS))
    if unknown:
        raise TypeError(f"{caller}() got an unexpected keyword argument {unknown[0]!r}")
    return {_TREE_KEYWORDS[key]: value for key, value in options.items()}


def make_processors(
    mode: str,
    loaded,
    sim: Simulator,
    *,
    initial_state: State | None = None,
    prompt_length: int | None = None,
    **tree: Unpack[TreeOptions],
) -> list:
    """The logits processors for ``mode`` (an empty list for ``free``; search mode does not decode).

    ``tree``: the state constraint's :class:`TreeOptions` (``max_steps`` 200 unless given).
    """
    from gideon_cd.errors import GideonError

    plan_tree_keywords("make_processors", dict(tree))
    check_mode(mode)
    if mode == "search":
        raise GideonError("search mode does not decode: it has no logits processors (plan() runs it as a search)")
    if mode == "free":
        return []
    if mode == "grammar":
        from gideon_cd.decoding.grammar import grammar_processor

        return [grammar_processor(loaded, sim.task)]
    from gideon_cd.decoding.state import StateConstraintProcessor

    return [
        StateConstraintProcessor(
            loaded.tokenizer,
            sim,
            initial_states=initial_state,
            prompt_length=prompt_length,
            **{"max_steps": 200, **tree},
        )
    ]
