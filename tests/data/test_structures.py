"""DPGC ``structures`` and relative pool counts: checked against the domain, drawn into solvable problems."""

from __future__ import annotations

import copy
import json

import pytest

from gideon_cd.data.dpgc import bundled_config, load_dpgc
from gideon_cd.data.generator import generate_problems
from gideon_cd.errors import ConfigError
from gideon_cd.pddl.logic import conjuncts
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import parse_task
from gideon_cd.pddl.validate import replay
from gideon_cd.planners.registry import get_planner
from gideon_cd.resources import domain_path

STRUCTURED = ("blocksworld", "gripper", "logistics", "ferry", "miconic", "spanner")


def config(name: str) -> dict:
    return json.loads(bundled_config(name).read_text(encoding="utf-8"))


@pytest.mark.parametrize("name", STRUCTURED)
def test_every_generated_problem_is_well_formed_and_solvable(name: str) -> None:
    domain = domain_path(name)
    planner = get_planner("builtin", weight=None)  # greedy: the test asks for a plan, not a short one
    sizes = set()
    for problem in generate_problems(domain, bundled_config(name), n=8, seed=11):
        task = parse_task(domain.read_text(encoding="utf-8"), problem.text)
        sizes.add(len(task.objects))
        result = planner.solve(task, time_limit=20)
        assert result.plan is not None, f"{name}: {problem.name} was not solved ({result.status})"
        assert replay(Simulator(task), result.plan).valid
    assert len(sizes) > 1, "sizes are ranges: one config draws problems of several sizes"


def test_blocksworld_states_are_towers_and_goals_only_stack() -> None:
    domain = domain_path("blocksworld")
    for problem in generate_problems(domain, bundled_config("blocksworld"), n=20, seed=3):
        task = parse_task(domain.read_text(encoding="utf-8"), problem.text)
        blocks = set(task.objects)
        on = {a[1]: a[2] for a in task.init if a[0] == "on"}
        table = {a[1] for a in task.init if a[0] == "ontable"}
        clear = {a[1] for a in task.init if a[0] == "clear"}
        assert table | set(on) == blocks and not table & set(on)
        assert clear == blocks - set(on.values())
        assert ("handempty",) in task.init
        assert {g.predicate for g in conjuncts(task.goal)} == {"on"}


def test_logistics_has_an_airport_and_a_truck_in_every_city() -> None:
    domain = domain_path("logistics")
    for problem in generate_problems(domain, bundled_config("logistics"), n=20, seed=5):
        init = parse_task(domain.read_text(encoding="utf-8"), problem.text).init
        city_of = {a[1]: a[2] for a in init if a[0] == "in-city"}
        cities = {a[1] for a in init if a[0] == "city"}
        airports = {a[1] for a in init if a[0] == "airport"}
        trucks = {a[1] for a in init if a[0] == "truck"}
        assert {city_of[a] for a in airports} == cities and len(airports) == len(cities)
        truck_cities = [city_of[a[2]] for a in init if a[0] == "at" and a[1] in trucks]
        assert sorted(truck_cities) == sorted(cities)


def test_spanner_has_at_least_as_many_spanners_as_nuts_and_a_one_way_corridor() -> None:
    domain = domain_path("spanner")
    for problem in generate_problems(domain, bundled_config("spanner"), n=20, seed=9):
        task = parse_task(domain.read_text(encoding="utf-8"), problem.text)
        kinds = {t: [o for o, typ in task.objects.items() if typ == t] for t in ("spanner", "nut", "location")}
        assert len(kinds["nut"]) <= len(kinds["spanner"]) <= len(kinds["nut"]) + 2
        links = [a for a in task.init if a[0] == "link"]
        assert len(links) == len(kinds["location"]) - 1
        assert ("link", "shed", "location1") in task.init


def test_miconic_destinations_differ_from_origins() -> None:
    domain = domain_path("miconic")
    for problem in generate_problems(domain, bundled_config("miconic"), n=20, seed=2):
        init = parse_task(domain.read_text(encoding="utf-8"), problem.text).init
        origin = {a[1]: a[2] for a in init if a[0] == "origin"}
        destination = {a[1]: a[2] for a in init if a[0] == "destin"}
        assert origin.keys() == destination.keys() and all(origin[p] != destination[p] for p in origin)


def broken(name: str, edit) -> dict:
    data = copy.deepcopy(config(name))
    edit(data)
    return data


@pytest.mark.parametrize(
    ("name", "edit", "path", "message"),
    [
        (
            "logistics",
            lambda d: d["structures"]["map"].update(items="places"),
            "structures.map.items",
            "unknown object pool 'places'",
        ),
        (
            "logistics",
            lambda d: d["structures"]["airports"].update(partition="nowhere"),
            "structures.airports.partition",
            "not a partition structure",
        ),
        (
            "blocksworld",
            lambda d: d["structures"]["start"].update(on="holding"),
            "structures.start.on",
            "'holding' takes 1 argument",
        ),
        (
            "miconic",
            lambda d: d["structures"]["origins"].update(at="passengers"),
            "structures.origins.predicate",
            "argument 2 of 'origin' must be of type floor",
        ),
        (
            "ferry",
            lambda d: d["goal_state"].update(structures=["cars_end"]),
            "goal_state.structures[0]",
            "unknown structure 'cars_end'",
        ),
        (
            "spanner",
            lambda d: d["objects_pools"]["spanners"].update(count={"pool": "bolts"}),
            "objects_pools.spanners.count.pool",
            "not declared before",
        ),
        (
            "gripper",
            lambda d: d["structures"]["balls_start"].update(sampler="scatter"),
            "structures.balls_start.sampler",
            "scatter",
        ),
    ],
    ids=["unknown-pool", "unknown-partition", "wrong-arity", "wrong-type", "unknown-structure", "count-of", "sampler"],
)
def test_bad_structures_are_refused_with_their_json_path(name, edit, path, message) -> None:
    with pytest.raises(ConfigError) as info:
        load_dpgc(broken(name, edit), domain_path(name))
    assert info.value.json_path == path, str(info.value)
    assert message in str(info.value)


def test_configs_without_structures_draw_as_before() -> None:
    """The joint-bar streams do not change: structures draw nothing unless a config declares them."""
    domain = domain_path("joint_bar")
    first = [p.key for p in generate_problems(domain, bundled_config("joint_bar"), n=5, seed=0)]
    data = config("joint_bar")
    data["structures"] = {}
    again = [p.key for p in generate_problems(domain, data, n=5, seed=0)]
    assert first == again


def test_a_derived_pool_is_checked_with_every_type_it_may_hold() -> None:
    """A pool picked from a partition of locations *and* men may hand a man to an argument that wants a location."""
    data = config("spanner")
    data["structures"] = {
        "mixed": {"sampler": "partition", "items": ["corridor", "men"], "groups": ["nuts"]},
        "picked": {"sampler": "pick_per_group", "partition": "mixed", "pool": "picked"},
        "spanners_start": {"sampler": "place", "objects": "spanners", "at": "picked", "predicate": "at"},
    }
    data["init_state"]["structures"] = ["spanners_start"]
    with pytest.raises(ConfigError) as info:
        load_dpgc(data, domain_path("spanner"))
    assert info.value.json_path == "structures.spanners_start.predicate"
    assert "must be of type location" in str(info.value) and "type man" in str(info.value)
