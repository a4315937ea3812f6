"""gideon-cd: neurosymbolic PDDL planning with simulator-constrained decoding.

Public API: :func:`load_task`, :func:`validate`, and (once a model is given or
bundled) :func:`plan` and :func:`stream_plan`.
"""

from __future__ import annotations

from .errors import GideonError
from .models import LoadedModel, load_model
from .planning import PlannedStep, PlanResult, plan, stream_plan
from .simulator import GroundAction, Simulator, State
from .task import Task, load_task
from .validate import ValidationReport, validate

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
