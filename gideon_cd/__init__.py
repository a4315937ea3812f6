"""gideon-cd: neurosymbolic PDDL planning with simulator-constrained decoding.

Public API: :func:`load_task` (files) and :func:`parse_task` (text) give a
:class:`Task` (its :class:`Domain` plus a problem); :func:`validate` (files) and
:func:`validate_text` (text) check a plan, :func:`shorten_plan` leaves out of one the actions
its goal does not need; and (once a model is given or
bundled) :func:`plan` and :func:`stream_plan` write one; :func:`plan_many` and
:func:`stream_plan_many` plan many problems, their rows decoded together;
:class:`PlanOptions` holds their options in one record; :func:`load_lite_model` runs a
small model with numpy instead of torch (greedy state and search modes, fast to start).

Names are imported on first use, so ``import gideon_cd`` (and any submodule,
such as the tarski-free plan-text parser) stays cheap.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_EXPORTS = {
    "GideonError": "gideon_cd.errors",
    "GroundAction": "gideon_cd.pddl.logic",
    "LoadedModel": "gideon_cd.lm.loading",
    "load_model": "gideon_cd.lm.loading",
    "load_lite_model": "gideon_cd.lm.lite",
    "plan_many": "gideon_cd.lm.batch",
    "stream_plan_many": "gideon_cd.lm.batch",
    "PlanOptions": "gideon_cd.lm.options",
    "PlannedStep": "gideon_cd.lm.planning",
    "PlanResult": "gideon_cd.lm.planning",
    "plan": "gideon_cd.lm.planning",
    "stream_plan": "gideon_cd.lm.planning",
    "Simulator": "gideon_cd.pddl.simulator",
    "State": "gideon_cd.pddl.state",
    "state_from_atoms": "gideon_cd.pddl.state",
    "Domain": "gideon_cd.pddl.task",
    "Task": "gideon_cd.pddl.task",
    "load_task": "gideon_cd.pddl.task",
    "parse_task": "gideon_cd.pddl.task",
    "ValidationReport": "gideon_cd.pddl.validate",
    "validate": "gideon_cd.pddl.validate",
    "validate_text": "gideon_cd.pddl.validate",
    "shorten_plan": "gideon_cd.pddl.shorten",
}

if TYPE_CHECKING:
    from gideon_cd.errors import GideonError
    from gideon_cd.lm.batch import plan_many, stream_plan_many
    from gideon_cd.lm.lite import load_lite_model
    from gideon_cd.lm.loading import LoadedModel, load_model
    from gideon_cd.lm.options import PlanOptions
    from gideon_cd.lm.planning import PlannedStep, PlanResult, plan, stream_plan
    from gideon_cd.pddl.logic import GroundAction
    from gideon_cd.pddl.shorten import shorten_plan
    from gideon_cd.pddl.simulator import Simulator
    from gideon_cd.pddl.state import State, state_from_atoms
    from gideon_cd.pddl.task import Domain, Task, load_task, parse_task
    from gideon_cd.pddl.validate import ValidationReport, validate, validate_text

__all__ = [
    "Domain",
    "GideonError",
    "GroundAction",
    "LoadedModel",
    "PlanOptions",
    "PlanResult",
    "PlannedStep",
    "Simulator",
    "State",
    "Task",
    "ValidationReport",
    "load_lite_model",
    "load_model",
    "load_task",
    "parse_task",
    "plan",
    "plan_many",
    "shorten_plan",
    "state_from_atoms",
    "stream_plan",
    "stream_plan_many",
    "validate",
    "validate_text",
]
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'gideon_cd' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # the next access skips this function
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
