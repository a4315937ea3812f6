"""The symbolic core: PDDL in (files or text), a compiled Task, the simulator, plans, validation, writing.

- :mod:`~gideon_cd.pddl.logic`: formulas, effects and ground values (``GroundAtom``, ``GroundAction``)
- :mod:`~gideon_cd.pddl.source`, :mod:`~gideon_cd.pddl.problem_reader`, :mod:`~gideon_cd.pddl.task`:
  reading PDDL (``load_task`` for files, ``parse_task`` for text) into a ``Task`` and its ``Domain``
- :mod:`~gideon_cd.pddl.state`, :mod:`~gideon_cd.pddl.query`, :mod:`~gideon_cd.pddl.simulator`:
  states, the query engine, successors and effects
- :mod:`~gideon_cd.pddl.plan_text`, :mod:`~gideon_cd.pddl.validate`, :mod:`~gideon_cd.pddl.writer`:
  plan text, validation, canonical PDDL out

Names are imported on first use, so the tarski-free modules stay free of it. (``validate``
is a module here; the function is ``gideon_cd.validate`` or ``gideon_cd.pddl.validate.validate``.)
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_EXPORTS = {
    "GroundAction": "gideon_cd.pddl.logic",
    "GroundAtom": "gideon_cd.pddl.logic",
    "ParsedPlan": "gideon_cd.pddl.plan_text",
    "format_plan": "gideon_cd.pddl.plan_text",
    "parse_plan": "gideon_cd.pddl.plan_text",
    "read_plan": "gideon_cd.pddl.plan_text",
    "Query": "gideon_cd.pddl.query",
    "Simulator": "gideon_cd.pddl.simulator",
    "State": "gideon_cd.pddl.state",
    "state_from_atoms": "gideon_cd.pddl.state",
    "ActionSchema": "gideon_cd.pddl.task",
    "Domain": "gideon_cd.pddl.task",
    "Task": "gideon_cd.pddl.task",
    "load_task": "gideon_cd.pddl.task",
    "parse_task": "gideon_cd.pddl.task",
    "write_domain": "gideon_cd.pddl.writer",
    "write_problem": "gideon_cd.pddl.writer",
}

if TYPE_CHECKING:
    from gideon_cd.pddl.logic import GroundAction, GroundAtom
    from gideon_cd.pddl.plan_text import ParsedPlan, format_plan, parse_plan, read_plan
    from gideon_cd.pddl.query import Query
    from gideon_cd.pddl.simulator import Simulator
    from gideon_cd.pddl.state import State, state_from_atoms
    from gideon_cd.pddl.task import ActionSchema, Domain, Task, load_task, parse_task
    from gideon_cd.pddl.writer import write_domain, write_problem

__all__ = [
    "ActionSchema",
    "Domain",
    "GroundAction",
    "GroundAtom",
    "ParsedPlan",
    "Query",
    "Simulator",
    "State",
    "Task",
    "format_plan",
    "load_task",
    "parse_plan",
    "parse_task",
    "read_plan",
    "state_from_atoms",
    "write_domain",
    "write_problem",
]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'gideon_cd.pddl' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
