"""A unified-planning problem as a gideon-cd task, and plans carried back to UP's own actions and objects
through the PDDL writer's name map (names UP allows and PDDL does not: spaces, a keyword, a case clash).

The engine built on this is checked through UP's public API in ``tests/up/test_engine.py``.
"""

from __future__ import annotations

import pytest

pytest.importorskip("unified_planning")

from gideon_cd.errors import GideonError  # noqa: E402
from gideon_cd.pddl.logic import GroundAction  # noqa: E402
from gideon_cd.planners import get_planner  # noqa: E402
from gideon_cd.up.translate import UPTask  # noqa: E402
from tests.up.test_engine import toy_problem  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # unified-planning's pyparsing calls


def test_the_task_has_pddl_names_and_the_plan_comes_back_as_the_problems_own_actions():
    problem, rooms, move = toy_problem()
    up_task = UPTask(problem)
    assert len(up_task.task.objects) == len(rooms)
    assert all(" " not in name and name == name.lower() for name in up_task.task.objects)
    result = get_planner("builtin").solve(up_task.task)
    assert result.solved and len(result.plan) == len(rooms) - 1
    plan = up_task.sequential_plan(result.plan)
    assert [a.action for a in plan.actions] == [move] * (len(rooms) - 1)
    walked = [rooms[0]] + [a.actual_parameters[1].object() for a in plan.actions]
    assert walked == rooms  # along the line of rooms, by UP's own objects
    text = up_task.plan_text(plan)
    assert [line for line in text.splitlines() if line.strip()] == [str(a) for a in result.plan]


def test_a_name_the_writer_never_wrote_is_an_error_naming_it():
    problem, _, _ = toy_problem()
    up_task = UPTask(problem)
    with pytest.raises(GideonError, match="gideon-cd answered 'teleport', which the PDDL written for UP does not name"):
        up_task.action_instance(GroundAction("teleport", ()))
