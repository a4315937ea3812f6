"""``PlanOptions``: the one record of what a caller may ask of a plan, shared by every way to plan.

:func:`~gideon_cd.lm.planning.plan`, :func:`~gideon_cd.lm.planning.stream_plan`,
:func:`~gideon_cd.lm.batch.plan_many` and :func:`~gideon_cd.lm.batch.stream_plan_many` take one
(``options=``) and keyword arguments over it; the CLI, the service, the unified-planning engine and the
benchmark each build one. What belongs to one call rather than to the options stays an argument of its
own: the decoding ``mode``, the ``initial_state`` to plan from, the ``stop_event`` that cancels it and
(for the batch) its batch size and workers.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from gideon_cd.decoding.modes import Mode
from gideon_cd.errors import GideonError
from gideon_cd.pddl.budget import DEFAULT_MAX_GROUNDING
from gideon_cd.planners.base import DEFAULT_TIME_LIMIT

__all__ = ["DEFAULT_MAX_NODES", "DEFAULT_TIME_LIMIT", "FALLBACKS", "PlanOptions"]

DEFAULT_MAX_NODES = 10_000  # search mode's node limit
FALLBACKS = ("builtin",)  # the searches a state-mode walk that ends short of the goal may hand over to


@dataclass(frozen=True)
class PlanOptions:
    """What the caller asks of one plan (every generation of a stepwise plan shares it).

    ``PlanOptions(max_steps=50, time_limit=5.0)`` passed as ``plan(domain, problem, options=...)`` plans as
    ``plan(domain, problem, max_steps=50, time_limit=5.0)`` does; a keyword argument given beside it wins.
    By default a plan has :data:`DEFAULT_TIME_LIMIT` seconds (60, the model-free planners' default too) and in
    state mode a walk that ends short of the goal hands the time left to the builtin h_FF search
    (``fallback``; :mod:`gideon_cd.lm.fallback`).
    """

    max_steps: int = 200  # actions at most
    temperature: float = 0.0  # 0: greedy; above 0: plain sampling (search mode: divides the logits)
    time_limit: float | None = DEFAULT_TIME_LIMIT  # seconds from the plan's start (its parsing done); None: no limit
    stop_at_goal: bool = True  # state mode: the plan ends at the first state where the goal holds
    avoid_loops: bool = True  # state mode: no action back to a state the plan has already visited
    any_domain: bool = False  # plan a domain the model was not trained on (else UnknownDomainError)
    max_nodes: int = DEFAULT_MAX_NODES  # search mode: the nodes it expands at most
    anytime: bool = False  # search mode only: after the first plan, search on for shorter ones
    helpful_pruning: bool = True  # state mode, a model with a helpful line: choose among the helpful actions
    max_grounding: int | None = DEFAULT_MAX_GROUNDING  # ground actions at most (refused before any is built); None: any
    shorten: bool | None = None  # leave out of a solved plan what its goal does not need; None: the call's default
    fallback: str | None = "builtin"  # state mode: where the walk ends short of the goal, search on (lm/fallback.py)
    restart_search: bool | None = None  # fallback from a dead end: search from the start; None: the call's default
    generate: dict[str, Any] = field(default_factory=dict, hash=False)  # passed on to ``model.generate``

    def merged(self, overrides: Mapping[str, Any], *, shorten: bool) -> PlanOptions:
        """These options with ``overrides`` (keyword arguments of a planning call) over them, as that call plans.

        A key that names a field replaces it; any other key is a ``model.generate`` option, added to
        :attr:`generate`. ``shorten`` is the call's default where neither sets it (``plan()`` shortens, a
        stream does not), and ``restart_search``'s too: a call that returns its plan whole may drop a walk
        that ended at a dead end for a search from the start, a stream keeps the steps it sent a prefix.
        """
        fields = {f.name for f in dataclasses.fields(self)}
        chosen = {k: v for k, v in overrides.items() if k in fields}
        extra = {k: v for k, v in overrides.items() if k not in fields}
        chosen["generate"] = {**chosen.get("generate", self.generate), **extra}
        merged = dataclasses.replace(self, **chosen)
        defaults = {name: shorten for name in ("shorten", "restart_search") if getattr(merged, name) is None}
        return dataclasses.replace(merged, **defaults) if defaults else merged

    def check(self, mode: Mode) -> None:
        """Refuse options that ``mode`` cannot honour (a :class:`GideonError`)."""
        if self.anytime and mode != Mode.SEARCH:
            raise GideonError(f"anytime applies to search mode only, not {mode} mode")
        if self.fallback is not None and self.fallback not in FALLBACKS:
            raise GideonError(f"fallback must be one of {', '.join(FALLBACKS)} or None, got {self.fallback!r}")

    @property
    def beams(self) -> int:
        """The beam width asked of ``model.generate`` (1: no beam search)."""
        return int(self.generate.get("num_beams", 1) or 1)
