"""gideon-cd: neurosymbolic PDDL planning with simulator-constrained decoding.

Public API: :func:`load_task`, :func:`validate`, and (once a model is given or
bundled) :func:`plan` and :func:`stream_plan`.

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
    "PlannedStep": "gideon_cd.lm.planning",
    "PlanResult": "gideon_cd.lm.planning",
    "plan": "gideon_cd.lm.planning",
    "stream_plan": "gideon_cd.lm.planning",
    "Simulator": "gideon_cd.pddl.simulator",
    "State": "gideon_cd.pddl.state",
    "Task": "gideon_cd.pddl.task",
    "load_task": "gideon_cd.pddl.task",
    "ValidationReport": "gideon_cd.pddl.validate",
    "validate": "gideon_cd.pddl.validate",
}

if TYPE_CHECKING:
    from gideon_cd.errors import GideonError
    from gideon_cd.lm.loading import LoadedModel, load_model
    from gideon_cd.lm.planning import PlannedStep, PlanResult, plan, stream_plan
    from gideon_cd.pddl.logic import GroundAction
    from gideon_cd.pddl.simulator import Simulator
    from gideon_cd.pddl.state import State
    from gideon_cd.pddl.task import Task, load_task
    from gideon_cd.pddl.validate import ValidationReport, validate

__all__ = sorted(_EXPORTS)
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
