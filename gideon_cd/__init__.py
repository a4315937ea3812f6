"""gideon-cd: neurosymbolic PDDL planning with simulator-constrained decoding.

Public API: :func:`load_task`, :func:`validate`, and (once a model is given or
bundled) :func:`plan` and :func:`stream_plan`.
"""

from __future__ import annotations

from gideon_cd.errors import GideonError
from gideon_cd.lm.loading import LoadedModel, load_model
from gideon_cd.lm.planning import PlannedStep, PlanResult, plan, stream_plan
from gideon_cd.pddl.simulator import GroundAction, Simulator, State
from gideon_cd.pddl.task import Task, load_task
from gideon_cd.pddl.validate import ValidationReport, validate

__all__ = [
    "GideonError",
    "GroundAction",
    "LoadedModel",
    "PlanResult",
    "PlannedStep",
    "Simulator",
    "State",
    "Task",
    "ValidationReport",
    "load_model",
    "load_task",
    "plan",
    "stream_plan",
    "validate",
]
__version__ = "0.1.0"
