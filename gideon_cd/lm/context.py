"""``PlanContext``: what every run of one plan shares, from its preparation to its last generation."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

from gideon_cd.decoding.modes import Mode
from gideon_cd.lm.options import PlanOptions
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.state import State


@dataclass(frozen=True)
class PlanContext:
    """What every run of one plan shares: the model, the simulator of the model's view of the task, the state
    the plan starts from (``None``: the problem's init), the decoding mode, the caller's options and the event
    that cancels the plan, when the plan began (a ``time.monotonic()`` value) and the prompts' left-out static
    facts (``None``: no static line).

    Made by :func:`gideon_cd.lm.planning.prepare_plan`; each step of a stepwise plan gets a copy with its own
    state, options and start (:class:`gideon_cd.lm.stepwise.StepwiseRun`)."""

    loaded: Any
    sim: Simulator
    state: State | None
    mode: Mode
    options: PlanOptions
    stop_event: threading.Event | None
    start: float
    constant_facts: frozenset | None = None
    prune_line: bool = False  # helpful_pruning asked for, and the model's domain allows it (model_prunes_line)
    detour_factor: float | None = None  # where a walk a search follows hands over (model_detour_factor; None: most)
    prompt_cache: Any = None  # the lite runtime's key/value cache the plan's generations share (lite.PromptCache)
