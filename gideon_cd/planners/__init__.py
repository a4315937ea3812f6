"""Classical planners behind one interface: ``get_planner(name).solve(domain, problem, ...)``.

Registered: ``fast-downward`` (default, alias ``lama-first``), ``builtin``
(search on our simulator), ``probe`` (external binary), ``lapkt`` (BFWS, optional extra),
``random`` (alias ``no-model``: the benchmark's no-model baseline, a random walk with loop
avoidance) and ``random-helpful`` (the same walk under the bundled model's helpful-action
pruning). Every plan a planner returns is replayed by our validator before it is reported as solved.
"""

from __future__ import annotations

from gideon_cd.planners.base import (
    DEFAULT_MEMORY_LIMIT_MB,
    DEFAULT_TIME_LIMIT,
    STATUSES,
    PlanFailure,
    Planner,
    PlannerResult,
)
from gideon_cd.planners.builtin import BuiltinPlanner
from gideon_cd.planners.fast_downward import FastDownwardPlanner
from gideon_cd.planners.lapkt import LapktPlanner
from gideon_cd.planners.probe import ProbePlanner
from gideon_cd.planners.random_policy import RandomHelpfulPolicy, RandomPolicy
from gideon_cd.planners.registry import (
    DEFAULT_PLANNER,
    available_planners,
    get_planner,
    planner_names,
    register_planner,
)

register_planner("fast-downward", FastDownwardPlanner, aliases=("lama-first", "fd"))
register_planner("builtin", BuiltinPlanner)
register_planner("probe", ProbePlanner)
register_planner("lapkt", LapktPlanner, aliases=("bfws",))
register_planner("random", RandomPolicy, aliases=("no-model",))
register_planner("random-helpful", RandomHelpfulPolicy)

__all__ = [
    "DEFAULT_MEMORY_LIMIT_MB",
    "DEFAULT_PLANNER",
    "DEFAULT_TIME_LIMIT",
    "STATUSES",
    "BuiltinPlanner",
    "FastDownwardPlanner",
    "LapktPlanner",
    "PlanFailure",
    "Planner",
    "PlannerResult",
    "ProbePlanner",
    "RandomHelpfulPolicy",
    "RandomPolicy",
    "available_planners",
    "get_planner",
    "planner_names",
    "register_planner",
]
