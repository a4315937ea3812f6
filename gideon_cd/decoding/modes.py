"""One interface for the three decoding modes: the logits processors each mode adds to ``generate``.

- ``free``: nothing masked; the output is parsed and validated afterwards.
- ``grammar``: syntax and argument types only (:mod:`gideon_cd.decoding.grammar`).
- ``state``: every step executable, EOS only at the goal (:mod:`gideon_cd.decoding.state`).
- ``search``: no decoding at all: a best-first search scores the applicable actions with
  the model (:mod:`gideon_cd.lm.search`); it has no logits processors.
"""

from __future__ import annotations

from collections.abc import Collection
from enum import StrEnum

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


def make_processors(  # noqa: PLR0913 -- the state constraint's keyword options, passed through
    mode: str,
    loaded,
    sim: Simulator,
    *,
    initial_state: State | None = None,
    prompt_length: int | None = None,
    max_steps: int = 200,
    stop_at_goal: bool = True,
    avoid_loops: bool = True,
    visited_states: tuple[State, ...] = (),
    preferred_actions: Collection[GroundAction] | None = None,
) -> list:
    """The logits processors for ``mode`` (an empty list for ``free``; search mode does not decode)."""
    from gideon_cd.errors import GideonError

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
            max_steps=max_steps,
            stop_at_goal=stop_at_goal,
            avoid_loops=avoid_loops,
            visited_states=visited_states,
            preferred_actions=preferred_actions,
        )
    ]
