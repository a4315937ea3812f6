"""The ``gideon-cd`` unified-planning engine, driven only through UP's public API.

Problems are read with UP's own PDDLReader (the bundled domains and their examples)
or built with UP's shortcuts; every plan the engine returns is checked by UP's own
``sequential_plan_validator``, and gideon-cd's validator must agree with it.
"""

from __future__ import annotations

import io

import pytest

up = pytest.importorskip("unified_planning")
from unified_planning.engines import (  # noqa: E402
    FailedValidationReason,
    PlanGenerationResultStatus,
    ValidationResultStatus,
)
from unified_planning.environment import Environment  # noqa: E402
from unified_planning.io import PDDLReader  # noqa: E402
from unified_planning.plans import SequentialPlan  # noqa: E402
from unified_planning.shortcuts import (  # noqa: E402
    BoolType,
    Fluent,
    InstantaneousAction,
    IntType,
    Object,
    OneshotPlanner,
    PlanValidator,
    Problem,
    UserType,
    get_environment,
)

import gideon_cd.up  # noqa: E402
from gideon_cd.errors import GideonError  # noqa: E402
from gideon_cd.pddl.plan_text import format_plan, read_plan  # noqa: E402
from gideon_cd.resources import bundled_domains, domain_path  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # unified-planning's pyparsing calls

EXAMPLES = [(n, p.stem) for n in bundled_domains() for p in sorted(domain_path(n).parent.glob("examples/*.pddl"))]
SOLVED = PlanGenerationResultStatus.SOLVED_SATISFICING
# UP's sequential_plan_validator grounds every forall effect: 19 s for a joint_bar plan, and more than
# ten minutes for a joint_bar_25 one (measured here), so both get ours; UP's verdict on a joint_bar plan
# is compared with ours in tests/pddl/test_differential_up.py.
UP_TOO_SLOW = {"joint_bar", "joint_bar_25"}


@pytest.fixture(scope="module", autouse=True)
def registered(one_torch_thread):
    gideon_cd.up.register()


@pytest.fixture(scope="module")
def known_domains() -> set[str]:
    """The domains the bundled model was trained on (the engine refuses the others unless ``any_domain``)."""
    from gideon_cd.lm.loading import load_model

    return set(load_model(None).domains)


def read_example(name: str, stem: str, with_plan: bool = False):
    folder = domain_path(name).parent
    reader = PDDLReader()
    problem = reader.parse_problem(str(folder / "domain.pddl"), str(folder / "examples" / f"{stem}.pddl"))
    if not with_plan:
        return problem
    plan_text = format_plan(read_plan(folder / "examples" / f"{stem}.plan").actions)  # some are timed (LPG's)
    return problem, reader.parse_plan_string(problem, plan_text)


def up_verdict(problem, plan) -> ValidationResultStatus:
    with PlanValidator(name="sequential_plan_validator") as validator:
        return validator.validate(problem, plan).status


def toy_problem() -> tuple[Problem, list[Object], InstantaneousAction]:
    """A robot walking a line of rooms whose UP names PDDL cannot take as they are (spaces, a keyword, a clash)."""
    place = UserType("Place Kind")
    robot_at = Fluent("Robot At", BoolType(), p=place)
    link = Fluent("link", BoolType(), a=place, b=place)
    move = InstantaneousAction("move!", src=place, dst=place)
    src, dst = move.parameter("src"), move.parameter("dst")
    move.add_precondition(robot_at(src))
    move.add_precondition(link(src, dst))
    move.add_effect(robot_at(dst), True)
    move.add_effect(robot_at(src), False)
    problem = Problem("Toy World")
    rooms = [Object(n, place) for n in ("Hall", "hall", "2nd floor", "and", "room-1")]
    problem.add_objects(rooms)
    problem.add_fluent(robot_at, default_initial_value=False)
    problem.add_fluent(link, default_initial_value=False)
    problem.add_action(move)
    problem.set_initial_value(robot_at(rooms[0]), True)
    for a, b in zip(rooms, rooms[1:]):
        problem.set_initial_value(link(a, b), True)
    problem.add_goal(robot_at(rooms[-1]))
    return problem, rooms, move


# ---------------------------------------------------------------- registration


def test_register_adds_one_engine_that_plans_and_validates():
    gideon_cd.up.register()  # a second call (the fixture made the first) changes nothing
    factory = get_environment().factory
    assert factory.engines.count("gideon-cd") == 1
    assert factory.preference_list.count("gideon-cd") == 1
    with OneshotPlanner(name="gideon-cd") as planner, PlanValidator(name="gideon-cd") as validator:
        assert planner.name == validator.name == "gideon-cd"
        assert planner.is_oneshot_planner() and validator.is_plan_validator()


def test_an_up_ini_file_registers_the_engine_without_code(tmp_path):
    ini = tmp_path / "up.ini"
    ini.write_text(gideon_cd.up.UP_INI)
    environment = Environment()
    assert "gideon-cd" not in environment.factory.engines
    environment.factory.configure_from_file(str(ini))
    with environment.factory.OneshotPlanner(name="gideon-cd") as planner:
        assert planner.name == "gideon-cd"


# ---------------------------------------------------------------- planning


@pytest.mark.slow  # loads the bundled model
def test_a_bundled_joint_bar_problem_is_solved_with_the_problems_own_actions_and_objects():
    problem = read_example("joint_bar", "problem_00001")
    out = io.StringIO()
    with OneshotPlanner(name="gideon-cd", params={"mode": "search", "time_limit": 60}) as planner:
        result = planner.solve(problem, output_stream=out)
    assert result.status == SOLVED, result.log_messages
    assert result.engine_name == "gideon-cd" and result.metrics["gideon_status"] == "solved"
    actions = result.plan.actions
    assert all(a.action in problem.actions for a in actions)  # UP's own action objects
    assert all(p.object() in problem.all_objects for a in actions for p in a.actual_parameters)
    assert len(actions) == int(result.metrics["steps"])
    # streamed as written; the plan returned is shortened, so never longer
    assert len(out.getvalue().splitlines()) == int(result.metrics["written_steps"]) >= len(actions)
    with PlanValidator(name="gideon-cd") as validator:  # UP's own validator checks it too, in the slow test below
        assert validator.validate(problem, result.plan).status == ValidationResultStatus.VALID


@pytest.mark.slow
@pytest.mark.parametrize(("name", "stem"), EXAMPLES)
def test_every_bundled_example_is_solved_or_refused_as_a_domain_the_model_does_not_know(name, stem, known_domains):
    problem = read_example(name, stem)
    with OneshotPlanner(name="gideon-cd", params={"mode": "search", "time_limit": 60}) as planner:
        result = planner.solve(problem)
    if name not in known_domains:
        assert result.status == PlanGenerationResultStatus.UNSUPPORTED_PROBLEM and result.plan is None
        assert "not trained on" in result.log_messages[0].message
        return
    assert result.status == SOLVED, result.log_messages
    if name in UP_TOO_SLOW:
        with PlanValidator(name="gideon-cd") as validator:
            assert validator.validate(problem, result.plan).status == ValidationResultStatus.VALID
    else:
        assert up_verdict(problem, result.plan) == ValidationResultStatus.VALID


@pytest.mark.slow  # loads the bundled model
def test_names_the_pddl_writer_mangled_come_back_as_the_problems_own_objects():
    problem, rooms, move = toy_problem()
    with OneshotPlanner(name="gideon-cd", params={"mode": "search", "any_domain": True}) as planner:
        result = planner.solve(problem)
    assert result.status == SOLVED, result.log_messages
    steps = [(a.action, tuple(p.object() for p in a.actual_parameters)) for a in result.plan.actions]
    assert steps == [(move, (a, b)) for a, b in zip(rooms, rooms[1:])]  # "hall" is not "Hall", "and" not "and_"
    assert up_verdict(problem, result.plan) == ValidationResultStatus.VALID


@pytest.mark.slow  # loads the bundled model
def test_anytime_search_to_the_end_of_a_small_space_is_solved_optimally():
    problem, rooms, _ = toy_problem()
    params = {"mode": "search", "any_domain": "true", "anytime": "true"}  # UP may hand parameters over as text
    with OneshotPlanner(name="gideon-cd", params=params) as planner:
        result = planner.solve(problem)
    assert result.status == PlanGenerationResultStatus.SOLVED_OPTIMALLY, result.log_messages
    assert len(result.plan.actions) == len(rooms) - 1
    assert up_verdict(problem, result.plan) == ValidationResultStatus.VALID


@pytest.mark.slow  # loads the bundled model
def test_a_domain_the_model_does_not_know_is_refused_with_ups_status():
    problem, _, _ = toy_problem()
    with OneshotPlanner(name="gideon-cd") as planner:
        result = planner.solve(problem)
    assert result.status == PlanGenerationResultStatus.UNSUPPORTED_PROBLEM and result.plan is None
    assert "any_domain" in result.log_messages[0].message


@pytest.mark.slow  # loads the bundled model
def test_engine_parameters_bound_the_plan_and_an_unsolved_plan_is_no_plan():
    problem = read_example("joint_bar", "problem_00001")
    with OneshotPlanner(name="gideon-cd", params={"mode": "state", "max_steps": 2, "fallback": "none"}) as planner:
        short = planner.solve(problem)  # the model alone
    assert short.status == PlanGenerationResultStatus.UNSOLVABLE_INCOMPLETELY and short.plan is None
    assert short.metrics["gideon_status"] == "step-limit" and short.metrics["steps"] == "2"
    assert "step-limit" in short.log_messages[0].message and "found_by" not in short.metrics
    with OneshotPlanner(name="gideon-cd", params={"mode": "state", "max_steps": 2}) as planner:
        finished = planner.solve(problem)  # by default the h_FF search plans on where the walk ended
    assert finished.status == PlanGenerationResultStatus.SOLVED_SATISFICING and finished.plan is not None
    assert finished.metrics["gideon_status"] == "solved" and finished.metrics["found_by"] == "model+search"
    with OneshotPlanner(name="gideon-cd", params={"mode": "grammar", "time_limit": 30}) as planner:
        hurried = planner.solve(problem, timeout=0.001)  # the call's timeout is tighter than the engine's
    assert hurried.status == PlanGenerationResultStatus.TIMEOUT and hurried.plan is None
    with pytest.raises(GideonError, match="unknown decoding mode"):
        OneshotPlanner(name="gideon-cd", params={"mode": "beam"})


def test_engine_parameters_are_the_plan_options_of_the_same_names_and_an_unknown_one_is_a_type_error():
    import dataclasses

    from gideon_cd.lm.options import PlanOptions
    from gideon_cd.up.engine import PARAMETERS, GideonEngine

    assert set(PARAMETERS) <= {f.name for f in dataclasses.fields(PlanOptions)}
    strings = {"max_steps": "7", "any_domain": "true", "shorten": "False", "time_limit": "2.5", "max_grounding": None}
    with OneshotPlanner(name="gideon-cd", params=strings) as planner:
        options = planner.options
    assert options == PlanOptions(max_steps=7, any_domain=True, shorten=False, time_limit=2.5, max_grounding=None)
    assert GideonEngine().options == PlanOptions(shorten=True)  # shortened by default, as plan()
    assert GideonEngine().options.time_limit == 60.0 and GideonEngine().options.fallback == "builtin"
    assert (
        GideonEngine(fallback="None").options.fallback is None and GideonEngine(fallback=None).options.fallback is None
    )
    with pytest.raises(TypeError, match="unknown gideon-cd engine parameter.* max_step;"):
        GideonEngine(max_step=3)


def test_a_numeric_problem_is_refused_with_ups_status():
    problem, rooms, move = toy_problem()
    battery = Fluent("battery", IntType(0, 10))
    problem.add_fluent(battery, default_initial_value=10)
    move.add_decrease_effect(battery, 1)
    with OneshotPlanner(name="gideon-cd") as planner:
        assert not planner.supports(problem.kind)
        with pytest.warns(UserWarning, match="cannot establish"):  # UP only warns for an engine chosen by name
            result = planner.solve(problem)
    assert result.status == PlanGenerationResultStatus.UNSUPPORTED_PROBLEM and result.plan is None
    assert "DECREASE_EFFECTS" in result.log_messages[0].message
    with PlanValidator(name="gideon-cd") as validator, pytest.warns(UserWarning, match="cannot establish"):
        verdict = validator.validate(problem, SequentialPlan([move(rooms[0], rooms[1])]))
    assert verdict.status == ValidationResultStatus.UNKNOWN


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize("name", [n for n in bundled_domains() if n not in UP_TOO_SLOW])
def test_the_validator_agrees_with_ups_on_the_examples_and_their_breakages(name):
    problem, plan = read_example(name, "problem_00001", with_plan=True)
    actions = plan.actions
    broken = {
        "valid": plan,
        "short": SequentialPlan(actions[:-1]),  # every step applies, the goal is not reached
        "skipped": SequentialPlan(actions[1:]),  # some step no longer applies
    }
    with PlanValidator(name="gideon-cd") as validator:
        verdicts = {k: validator.validate(problem, p) for k, p in broken.items()}
    assert {k: v.status for k, v in verdicts.items()} == {k: up_verdict(problem, p) for k, p in broken.items()}
    assert verdicts["valid"].status == ValidationResultStatus.VALID
    assert verdicts["short"].reason == FailedValidationReason.UNSATISFIED_GOALS
    if verdicts["skipped"].status == ValidationResultStatus.INVALID:
        assert verdicts["skipped"].reason == FailedValidationReason.INAPPLICABLE_ACTION
        assert verdicts["skipped"].inapplicable_action in actions[1:]
