"""One meaning for "plan from these atoms": the given fluent facts hold, static facts come from the problem."""

from __future__ import annotations

import pytest

from gideon_cd.errors import GideonError
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.state import State, parse_atom, state_from_atoms
from gideon_cd.pddl.task import Task, load_task
from gideon_cd.resources import domain_path, domains_dir

EXAMPLE = domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl"


@pytest.fixture(scope="module")
def task() -> Task:
    return load_task(domain_path("joint_bar"), EXAMPLE)


def fluent_and_one_static(task: Task) -> list[tuple[str, ...]]:
    """Every fluent fact of the problem's init, plus one static fact (an ``affected`` one) repeated."""
    fluent = sorted(a for a in task.init if a[0] not in task.static_predicates)
    static = sorted(a for a in task.init if a[0] == "affected")
    return [*fluent, static[0]]


def test_static_facts_always_come_from_the_init(task: Task) -> None:
    atoms = fluent_and_one_static(task)
    assert len(task.init) == 45 and len(atoms) == 7
    state = state_from_atoms(task, atoms)
    assert isinstance(state, State) and state == task.init  # 45 atoms: every static fact is kept
    assert state_from_atoms(task, atoms[:-1]) == state  # repeating a static fact changes nothing
    assert state_from_atoms(task, state) == state  # a full state gives itself back


def test_fluent_facts_not_given_are_false(task: Task) -> None:
    atoms = fluent_and_one_static(task)
    dropped = atoms[0]
    state = state_from_atoms(task, atoms[1:])
    assert dropped not in state and state == task.init - {dropped}


def test_text_and_tuples_give_the_same_state(task: Task) -> None:
    atoms = fluent_and_one_static(task)
    as_text = [f"({' '.join(a)})" for a in atoms]
    shouty = [" ".join(a).upper() for a in atoms]  # no parentheses, upper case
    assert state_from_atoms(task, as_text) == state_from_atoms(task, atoms) == state_from_atoms(task, shouty)
    assert parse_atom(" ( in-centre  joint1 ) ") == ("in-centre", "joint1")


@pytest.mark.parametrize(
    ("atom", "message"),
    [
        ("(flying link1)", "unknown predicate 'flying'"),
        ("(in-centre nowhere)", "unknown object 'nowhere'"),
        ("(in-centre joint1 joint2)", "'in-centre' takes 1 argument(s), got 2"),
        ("(in-centre link1)", "must be of type joint"),
        ("(in-centre (joint1))", "not a ground atom"),
        ("()", "not a ground atom"),
        ("(connected joint3 link1)", "static fact"),  # static, and not in the problem's init
    ],
)
def test_bad_atoms_are_errors_at_their_json_path(task: Task, atom: str, message: str) -> None:
    with pytest.raises(GideonError, match=message.replace("(", r"\(").replace(")", r"\)")) as info:
        state_from_atoms(task, ["(in-centre joint1)", atom], where="$.state")
    assert info.value.json_path == "$.state[1]"


def test_the_state_is_what_the_simulator_plans_from(task: Task) -> None:
    """A state one step into the reference plan, given without its static facts, is that very state."""
    sim = Simulator(task)
    after = sim.apply(sim.initial_state, sim.applicable(sim.initial_state)[0])
    fluent = [a for a in after if a[0] not in task.static_predicates]
    assert state_from_atoms(task, fluent) == after


@pytest.mark.slow
def test_plan_and_the_service_plan_from_the_same_state(task: Task, tmp_path) -> None:
    """``plan(initial_state=...)`` and ``POST /v1/plan {"state": ...}`` build the same State from the same atoms."""
    from fastapi.testclient import TestClient

    from gideon_cd.lm.loading import load_model
    from gideon_cd.lm.planning import plan, stream_plan
    from gideon_cd.service import ServiceConfig, create_app
    from tests.helpers.tiny_models import save_tiny

    atoms = [f"({' '.join(a)})" for a in fluent_and_one_static(task)]
    model = load_model(save_tiny(tmp_path / "tiny"), device="cpu")
    library = plan(domain_path("joint_bar"), EXAMPLE, model, initial_state=atoms, max_steps=0, fallback=None)
    seen = []

    def recording(*args, **kwargs):  # the real planner; the state it gets is recorded
        seen.append(kwargs["initial_state"])
        return stream_plan(*args, **kwargs)

    app = create_app(model, ServiceConfig(max_concurrency=1), stream_plan=recording)
    with TestClient(app) as client:
        body = {"domain_name": "joint_bar", "problem": EXAMPLE.read_text(), "state": atoms, "max_steps": 1}
        response = client.post("/v1/plan", json=body)
    assert response.status_code == 200, response.text
    assert library.report.final_state == seen[0] == task.init  # all 45 atoms on both paths
