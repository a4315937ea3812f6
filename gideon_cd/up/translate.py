"""A unified-planning ``Problem`` as a gideon-cd :class:`~gideon_cd.pddl.task.Task`, and plans both ways.

The problem is written with UP's own :class:`~unified_planning.io.PDDLWriter` and read
with :func:`gideon_cd.pddl.task.parse_task`. The writer may rename things (PDDL names
are stricter than UP's: ``Room A`` becomes ``room_a``, a name clash gets ``_0``), so
every name gideon-cd answers with is mapped back through that writer's own name map
(:meth:`~unified_planning.io.PDDLWriter.get_item_named`), never by string matching.
"""

from __future__ import annotations

from typing import Any

from unified_planning.io import PDDLWriter
from unified_planning.plans import ActionInstance, SequentialPlan

from gideon_cd.errors import GideonError
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.task import Task, parse_task


class UPTask:
    """One UP problem: its PDDL text, the :class:`Task` gideon-cd compiled from it, and the names back."""

    def __init__(self, problem: Any) -> None:
        self.problem = problem
        self.writer = PDDLWriter(problem)
        self.domain_text = self.writer.get_domain()
        self.problem_text = self.writer.get_problem()
        self.task: Task = parse_task(self.domain_text, self.problem_text)

    def action_instance(self, action: GroundAction) -> ActionInstance:
        """``action`` (in the written PDDL's names) as an instance of the problem's own UP action and objects."""
        schema = self._item(action.name)
        return ActionInstance(schema, tuple(self._item(arg) for arg in action.args))

    def sequential_plan(self, actions: list[GroundAction]) -> SequentialPlan:
        return SequentialPlan([self.action_instance(a) for a in actions], environment=self.problem.environment)

    def plan_text(self, plan: SequentialPlan) -> str:
        """A UP plan as PDDL plan text in the written PDDL's names."""
        return self.writer.get_plan(plan)

    def _item(self, name: str) -> Any:
        try:
            return self.writer.get_item_named(name)
        except Exception as exc:  # UPException: a name the writer never wrote
            raise GideonError(f"gideon-cd answered {name!r}, which the PDDL written for UP does not name") from exc
