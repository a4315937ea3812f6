"""Action costs (:action-costs) through the real parser, simulator, writer and validator; every other numeric
construct refused at once with its file, line and column."""

from __future__ import annotations

import re
import warnings

import pytest

from gideon_cd.cli import main
from gideon_cd.errors import PDDLError, UnsupportedRequirementError
from gideon_cd.pddl.logic import Atom, GroundAction
from gideon_cd.pddl.plan_text import read_plan
from gideon_cd.pddl.problem_reader import read_problem
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.source import Source
from gideon_cd.pddl.task import load_task, parse_task
from gideon_cd.pddl.validate import replay, validate, validate_text
from gideon_cd.pddl.writer import write_domain, write_problem
from tests.helpers.paths import FIXTURES

COSTS = FIXTURES / "costs"
DOMAIN = COSTS / "domain.pddl"
DOMAIN_TEXT = DOMAIN.read_text()
P1 = COSTS / "p1.pddl"
P1_TEXT = P1.read_text()
UNIT = COSTS / "unit.pddl"
PORTER = FIXTURES / "learning" / "domain.pddl"  # the same domain without costs


def go(a: str, b: str) -> GroundAction:
    return GroundAction("go", (a, b))


def test_functions_cost_effects_values_and_metric_are_read() -> None:
    task = load_task(DOMAIN, P1, cache=False)
    assert task.domain.functions == {"total-cost": (), "corridor-length": ("room", "room")}
    costs = {schema.name: schema.cost for schema in task.actions}
    assert costs == {"go": Atom("corridor-length", ("?from", "?to")), "lift": 2, "put": 0}  # no cost effect: 0
    assert task.numeric[("corridor-length", "room1", "room3")] == 5 and task.numeric[("total-cost",)] == 0
    assert task.minimize_cost and task.action_costs
    assert task.action_cost(go("room1", "room3")) == 5 and task.action_cost(go("room1", "room2")) == 1
    assert task.action_cost(GroundAction("lift", ("parcel1", "room3"))) == 2
    assert task.action_cost(GroundAction("put", ("parcel1", "room1"))) == 0  # no cost effect: free, as in FD


def test_without_the_metric_every_action_costs_one() -> None:
    task = load_task(DOMAIN, UNIT)
    assert not task.minimize_cost and not task.action_costs
    assert task.action_cost(go("room1", "room3")) == 1
    assert task.plan_cost(read_plan(COSTS / "p1-shortest.plan").actions) == 4


def test_a_domain_without_costs_has_unit_costs() -> None:
    task = load_task(PORTER, FIXTURES / "learning" / "p1.pddl")
    assert task.domain.functions == {} and not task.domain.has_action_costs and not task.action_costs
    assert task.action_cost(go("room1", "room2")) == 1


def test_the_fast_problem_reader_gives_what_tarski_gives() -> None:
    slow = load_task(DOMAIN, P1, cache=False)
    load_task(DOMAIN, P1)  # fills the domain cache
    fast = load_task(DOMAIN, P1)
    assert read_problem(Source.from_file(P1, "problem"), slow.domain) is not None  # it did not fall back
    for name in ("objects", "init", "goal", "numeric", "minimize_cost"):
        assert getattr(fast, name) == getattr(slow, name), name


def test_cost_effects_change_no_state() -> None:
    """The costs domain steps exactly as the same domain without costs: same successors, same states."""
    problem = re.sub(r"\(= \([^()]*\) \d+\)|\(:metric minimize \(total-cost\)\)", "", P1_TEXT)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the problem names the domain porter-costs
        plain = Simulator(parse_task(PORTER.read_text(), problem))
    costed = Simulator(load_task(DOMAIN, P1))
    frontier = [costed.initial_state]
    seen = set(frontier)
    while frontier:
        state = frontier.pop()
        successors = list(costed.successors(state))
        assert successors == list(plain.successors(state))
        for _, after in successors:
            if after not in seen:
                seen.add(after)
                frontier.append(after)
    assert len(seen) > 10


def test_the_validator_reports_length_and_cost() -> None:
    cheapest = validate(DOMAIN, P1, COSTS / "p1-cheapest.plan")
    shortest = validate(DOMAIN, P1, COSTS / "p1-shortest.plan")
    assert cheapest.valid and (cheapest.plan_length, cheapest.plan_cost) == (6, 6)
    assert shortest.valid and (shortest.plan_length, shortest.plan_cost) == (4, 12)
    assert shortest.summary() == "valid plan of 4 steps, cost 12"
    assert shortest.to_dict()["plan_cost"] == 12 and shortest.to_dict()["action_costs"] is True
    unit = validate(DOMAIN, UNIT, COSTS / "p1-shortest.plan")
    assert (unit.plan_cost, unit.action_costs, unit.summary()) == (4, False, "valid plan of 4 steps")


def test_an_invalid_plan_costs_its_executed_steps() -> None:
    report = validate_text(DOMAIN_TEXT, P1_TEXT, "(go room1 room2)\n(lift parcel1 room2)\n")
    assert not report.valid and report.failure.kind == "precondition"
    assert (report.executable_steps, report.plan_cost) == (1, 1)


def test_a_cost_the_init_does_not_give_fails_the_step() -> None:
    problem = P1_TEXT.replace("(= (corridor-length room1 room3) 5)", "")
    task = parse_task(DOMAIN_TEXT, problem)
    report = replay(Simulator(task), [go("room1", "room2"), go("room2", "room1"), go("room1", "room3")])
    assert not report.valid and report.failure.step == 3 and report.failure.kind == "undefined-cost"
    assert "(corridor-length room1 room3)" in report.failure.message and report.plan_cost == 2
    with pytest.raises(PDDLError, match=r"cost of \(go room1 room3\) is undefined"):
        task.action_cost(go("room1", "room3"))


def test_the_writer_keeps_the_costs() -> None:
    task = load_task(DOMAIN, P1)
    domain, problem = write_domain(task), write_problem(task)
    assert ":action-costs" in domain and "(increase (total-cost) (corridor-length ?from ?to))" in domain
    assert "(= (corridor-length room1 room3) 5)" in problem and "(:metric minimize (total-cost))" in problem
    again = parse_task(domain, problem, cache=False)
    assert [a.cost for a in again.actions] == [a.cost for a in task.actions]
    assert again.numeric == task.numeric and again.minimize_cost and again.domain.functions == task.domain.functions
    plain = load_task(PORTER, FIXTURES / "learning" / "p1.pddl")
    assert ":action-costs" not in write_domain(plain) and ":metric" not in write_problem(plain)


def test_validate_command_prints_the_cost(capsys) -> None:
    assert main(["validate", str(DOMAIN), str(P1), str(COSTS / "p1-cheapest.plan")]) == 0
    assert capsys.readouterr().out.strip() == "valid plan of 6 steps, cost 6"


# --- refused at once, at their place ---------------------------------------------------------------------------

GO_EFFECT = "(increase (total-cost) (corridor-length ?from ?to))"
# (the domain's text, what replaces it, where in that the error points, the reason)
REFUSED_IN_DOMAIN = [
    (GO_EFFECT, "(decrease (total-cost) 1)", "(decrease", "numeric effect (decrease ...)"),
    (GO_EFFECT, "(assign (total-cost) 1)", "(assign", "numeric effect (assign ...)"),
    (GO_EFFECT, "(increase (corridor-length ?from ?to) 1)", "(increase", "only (total-cost) may be increased"),
    (GO_EFFECT, "(increase (total-cost) (+ 1 2))", "(increase", "non-negative number or a function term"),
    (GO_EFFECT, "(increase (total-cost) -1)", "(increase", "non-negative number or a function term"),
    (GO_EFFECT, "(when (free) (increase (total-cost) 1))", "(increase", "cost effect in a when or forall effect"),
    (GO_EFFECT, "(forall (?p - parcel) (increase (total-cost) 1))", "(increase", "cost effect in a when or forall"),
    (GO_EFFECT, f"{GO_EFFECT} (increase (total-cost) 1)", "(increase (total-cost) 1)", "one (increase (total-cost)"),
    ("(link ?from ?to))", "(link ?from ?to) (> (corridor-length ?from ?to) 2))", "(>", "numeric comparison (> ...)"),
    ("(link ?from ?to))", "(link ?from ?to) (= (corridor-length ?from ?to) 2))", "(=", "function term in (= ...)"),
    ("(robot-at ?from)", "(robot-at (where ?from))", "(robot-at", "function term in (robot-at ...)"),
    ("(corridor-length ?a - room ?b - room) - number", "(where ?p - parcel) - room", "(where", "'where' of type room"),
]


def _position(text: str, index: int) -> tuple[int, int]:
    return text.count("\n", 0, index) + 1, index - text.rfind("\n", 0, index)


def _changed(text: str, old: str, new: str, at: str) -> tuple[str, tuple[int, int]]:
    """``text`` with ``old`` replaced by ``new`` once, and the line and column of ``at`` in ``new`` there."""
    assert old in text and at in new
    changed = text.replace(old, new, 1)
    return changed, _position(changed, text.index(old) + new.index(at))


@pytest.mark.parametrize(("old", "new", "at", "reason"), REFUSED_IN_DOMAIN)
def test_numeric_constructs_beyond_action_costs_are_refused_with_their_place(tmp_path, old, new, at, reason) -> None:
    domain, place = _changed(DOMAIN_TEXT, old, new, at)
    path = tmp_path / "domain.pddl"
    path.write_text(domain)
    with pytest.raises(UnsupportedRequirementError, match=re.escape(reason)) as info:
        load_task(path, P1)
    assert (info.value.file, info.value.line, info.value.column) == (str(path), *place)


REFUSED_IN_PROBLEM = [
    ("(:metric minimize (total-cost))", "(:metric maximize (total-cost))", "(:metric", "only the metric"),
    ("(:metric minimize (total-cost))", "(:metric minimize (total-time))", "(:metric", "only the metric"),
    ("(= (total-cost) 0)", "(= (total-cost) zero)", "(=", "must be a non-negative number"),
    ("(robot-at room1)", "(at 10 (robot-at room1))", "(at", "timed initial literals"),
    ("(at parcel1 room1)", "(at parcel1 room1) (< (total-cost) 9)", "(<", "numeric comparison (< ...)"),
]


@pytest.mark.parametrize(("old", "new", "at", "reason"), REFUSED_IN_PROBLEM)
def test_numeric_problem_constructs_are_refused_with_their_place(old, new, at, reason) -> None:
    problem, place = _changed(P1_TEXT, old, new, at)
    with pytest.raises(UnsupportedRequirementError, match=re.escape(reason)) as info:
        parse_task(DOMAIN_TEXT, problem, problem_file="p.pddl")
    assert (info.value.file, info.value.line, info.value.column) == ("p.pddl", *place)


def test_functions_without_the_action_costs_requirement_stay_refused() -> None:
    domain = DOMAIN_TEXT.replace(" :action-costs", "")
    with pytest.raises(UnsupportedRequirementError, match="numeric-fluents.*need the requirement :action-costs"):
        parse_task(domain, P1_TEXT)


def test_numeric_fluents_declared_stay_refused() -> None:
    domain = DOMAIN_TEXT.replace(":action-costs", ":action-costs :numeric-fluents")
    with pytest.raises(UnsupportedRequirementError, match="requirement :numeric-fluents is not supported"):
        parse_task(domain, P1_TEXT)
