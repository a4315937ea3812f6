"""The simulator: lifted successors equal brute-force grounding; effect semantics; goals."""

from __future__ import annotations

import itertools
import random
import warnings
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gideon_cd.errors import GideonError, InapplicableActionError
from gideon_cd.pddl.logic import GroundAction, conjuncts, free_variables
from gideon_cd.pddl.plan_text import read_plan
from gideon_cd.pddl.simulator import Simulator, State
from gideon_cd.pddl.task import Task, load_task
from gideon_cd.pddl.validate import replay
from tests.helpers.paths import CORE_FIXTURES

FIXTURES = CORE_FIXTURES
JB = FIXTURES / "joint_bar"


def brute_force_applicable(sim: Simulator, state: State) -> list[GroundAction]:
    """Every typed grounding of every schema whose precondition holds: the definition of applicability.

    Parameters are enumerated in order over all objects of their type; a conjunct
    is tested as soon as its variables are bound, which only skips groundings
    that would fail it (the macro joint-bar schemas have 63 million groundings).
    No joins, no indexes: independent of the simulator's lifted search.
    """
    return [a for schema in sim.task.actions for a in sorted(set(_groundings(sim, state, schema)))]


def _groundings(sim: Simulator, state: State, schema) -> Iterator[GroundAction]:
    names = schema.parameter_names
    parts = conjuncts(schema.precondition)
    ready = [
        [p for p in parts if free_variables(p) and max(names.index(v) for v in free_variables(p)) == i]
        for i in range(len(names))
    ]
    if not all(sim.holds(p, state, {}) for p in parts if not free_variables(p)):
        return

    def extend(binding: dict[str, str], i: int) -> Iterator[GroundAction]:
        if i == len(names):
            if sim.holds(schema.precondition, state, binding):
                yield GroundAction(schema.name, tuple(binding[n] for n in names))
            return
        for obj in sim.task.objects_of(schema.parameters[i][1]):
            bound = {**binding, names[i]: obj}
            if all(sim.holds(p, state, bound) for p in ready[i]):
                yield from extend(bound, i + 1)

    yield from extend({}, 0)


def all_ground_atoms(task: Task) -> list[tuple[str, ...]]:
    return [
        (name, *args)
        for name, types in task.predicates.items()
        for args in itertools.product(*(task.objects_of(t) for t in types))
    ]


def load(domain: Path, problem: Path) -> Task:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_task(domain, problem)


ADL = load(FIXTURES / "adl.pddl", FIXTURES / "adl-p1.pddl")
BLOCKS = load(FIXTURES / "blocks.pddl", FIXTURES / "blocks-p1.pddl")
JB_NOMACRO = load(JB / "no-macro" / "domain.pddl", JB / "no-macro" / "00001.pddl")
JB_MACRO = load(JB / "macro" / "domain.pddl", JB / "macro" / "00001.pddl")


def plan_states(task: Task, plan: Path) -> list[State]:
    sim = Simulator(task)
    states = [sim.initial_state]
    for action in read_plan(plan).actions:
        states.append(sim.apply(states[-1], action))
    return states


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), which=st.sampled_from(["adl", "blocks"]))
def test_lifted_equals_brute_force_on_random_states(data, which) -> None:
    task = ADL if which == "adl" else BLOCKS
    sim = Simulator(task)
    atoms = all_ground_atoms(task)
    chosen = data.draw(st.lists(st.sampled_from(atoms), max_size=len(atoms), unique=True))
    # Bias towards states where something is applicable: keep a robot somewhere most of the time.
    if which == "adl" and data.draw(st.booleans()):
        chosen.append(("robot-at", data.draw(st.sampled_from(task.objects_of("room")))))
    state = State(chosen)
    assert sim.applicable(state) == brute_force_applicable(sim, state)


@pytest.mark.parametrize("which", ["no-macro", "macro"])
def test_lifted_equals_brute_force_along_joint_bar_plans(which) -> None:
    task = JB_NOMACRO if which == "no-macro" else JB_MACRO
    plan = JB / which / ("00001.probe.plan" if which == "no-macro" else "00001.plan")
    sim = Simulator(task)
    for state in plan_states(task, plan):
        lifted = sim.applicable(state)
        assert lifted and lifted == brute_force_applicable(sim, state)


def test_lifted_equals_brute_force_along_reference_plans(reference_dir: Path) -> None:
    for domain, folder, plans in (("domain_m_0", "no-macro", "plans-val-format"), ("domain_m_25_B", "macro", "plans")):
        for problem in sorted((reference_dir / folder / "problems").glob("*.pddl"))[::25]:
            task = load(reference_dir / "domains" / f"{domain}.pddl", problem)
            sim = Simulator(task)
            for state in plan_states(task, reference_dir / folder / plans / f"{problem.stem}.plan")[::4]:
                assert sim.applicable(state) == brute_force_applicable(sim, state)


def test_successors_are_each_applicable_action_applied_and_kept_per_state() -> None:
    """A state's successors are its applicable actions with the states after them, the same list when asked
    again (the simulator keeps it for the plan's decoding, shortening and search), and a fresh simulator agrees."""
    sim = Simulator(JB_MACRO)
    for state in plan_states(JB_MACRO, JB / "macro" / "00001.plan"):
        found = sim.successors(state)
        assert found == [(a, sim.apply(state, a)) for a in brute_force_applicable(sim, state)]
        assert sim.successors(state) is found
        assert Simulator(JB_MACRO).successors(state) == found


def test_lifted_equals_brute_force_on_joint_bar_random_states() -> None:
    """Random joint-bar states: the reference statics plus random fluents."""
    rng = random.Random(7)
    for task in (JB_NOMACRO, JB_MACRO):
        sim = Simulator(task)
        static = {a for a in task.init if a[0] in task.static_predicates}
        fluents = [a for a in all_ground_atoms(task) if a[0] not in task.static_predicates]
        for _ in range(15):
            state = State(static | set(rng.sample(fluents, rng.randint(0, 40))))
            assert sim.applicable(state) == brute_force_applicable(sim, state)


def test_order_is_deterministic() -> None:
    states = plan_states(JB_NOMACRO, JB / "no-macro" / "00001.probe.plan")
    other = Simulator(load_task(JB / "no-macro" / "domain.pddl", JB / "no-macro" / "00001.pddl", cache=False))
    sim = Simulator(JB_NOMACRO)
    names = [a.name for a in JB_NOMACRO.actions]
    for state in states:
        first = sim.applicable(state)
        assert first == sim.applicable(State(set(state))) == other.applicable(state)
        assert first == sorted(first, key=lambda a: (names.index(a.name), a.args))


# --- effects -------------------------------------------------------------------------------------

ADL_SIM = Simulator(ADL)
IN_HALL = State({("robot-at", "hall"), ("door", "hall", "kitchen"), ("lit", "kitchen")})


def test_add_and_delete_same_atom_keeps_it() -> None:
    """``(and (not (robot-at ?r)) (robot-at ?r))``: deletes first, then adds."""
    after = ADL_SIM.apply(IN_HALL, GroundAction("stay", ("hall",)))
    assert after == IN_HALL


def test_conditions_are_evaluated_in_the_state_before() -> None:
    toggle = GroundAction("toggle", ("hall",))
    on = ADL_SIM.apply(IN_HALL, toggle)
    assert ("lit", "hall") in on  # (when (lit ?r) (not (lit ?r))) saw the old state: no delete
    assert ("lit", "hall") not in ADL_SIM.apply(on, toggle)
    light = GroundAction("light", ("hall",))
    assert ("lit", "hall") in ADL_SIM.apply(IN_HALL, light)
    assert ("lit", "hall") in ADL_SIM.apply(on, light)  # conditional delete, then the add wins


def test_forall_when_and_nested_effects() -> None:
    state = State({("robot-at", "hall"), ("door", "hall", "kitchen"), ("holding", "k1"), ("at", "k1", "hall")})
    moved = ADL_SIM.apply(state, GroundAction("move", ("hall", "kitchen")))
    assert moved == State(
        {("robot-at", "kitchen"), ("door", "hall", "kitchen"), ("holding", "k1"), ("at", "k1", "kitchen")}
    )
    at_vault = State({("robot-at", "vault"), ("holding", "k1"), ("holding", "crate"), ("at", "crate", "vault")})
    dropped = ADL_SIM.apply(at_vault, GroundAction("drop-all", ("vault",)))
    # ?i = k1 goes into the crate; the crate is never put inside itself ((not (= ?b ?i))).
    assert dropped == State({("robot-at", "vault"), ("at", "crate", "vault"), ("inside", "k1", "crate")})


def test_preconditions_with_quantifiers_disjunction_and_imply() -> None:
    sim = ADL_SIM
    locked = State(
        {("robot-at", "kitchen"), ("door", "kitchen", "vault"), ("locked", "vault"), ("opens", "k1", "vault")}
    )
    assert not sim.is_applicable(locked, GroundAction("move", ("kitchen", "vault")))
    assert sim.false_preconditions(locked, GroundAction("move", ("kitchen", "vault"))) == [
        "(or (not (locked vault)) (exists (?k - key) (and (holding ?k) (opens ?k vault))))"
    ]
    assert sim.is_applicable(locked | {("holding", "k1")}, GroundAction("move", ("kitchen", "vault")))
    assert not sim.is_applicable(locked, GroundAction("light", ("vault",)))  # forall over keys
    vault = State({("robot-at", "vault"), ("locked", "vault"), ("at", "crate", "vault")})
    assert not sim.is_applicable(vault, GroundAction("pick", ("crate", "vault")))  # imply: needs master
    assert sim.is_applicable(vault | {("holding", "master")}, GroundAction("pick", ("crate", "vault")))


def test_applying_an_inapplicable_action_raises() -> None:
    with pytest.raises(
        InapplicableActionError, match=r"\(move kitchen hall\) is not applicable: .*\(robot-at kitchen\)"
    ):
        ADL_SIM.apply(IN_HALL, GroundAction("move", ("kitchen", "hall")))
    for bad in (GroundAction("fly", ()), GroundAction("move", ("hall",)), GroundAction("move", ("hall", "k1"))):
        with pytest.raises(GideonError):
            ADL_SIM.apply(IN_HALL, bad)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10**6), which=st.sampled_from(["adl", "jb", "jb25"]), length=st.integers(0, 25))
def test_random_walks_are_executable(seed, which, length) -> None:
    task = {"adl": ADL, "jb": JB_NOMACRO, "jb25": JB_MACRO}[which]
    sim = Simulator(task)
    rng = random.Random(seed)
    state, walk = sim.initial_state, []
    for _ in range(length):
        options = sim.applicable(state)
        if not options:
            break
        action = rng.choice(options)
        walk.append(action)
        state = sim.apply(state, action)
    report = replay(sim, walk)
    assert report.executable_steps == len(walk) and report.failure is None
    assert report.final_state == state
    assert report.valid == sim.goal_reached(state)
    inapplicable = [a for a in brute_force_candidates(sim, state, rng) if a not in set(sim.applicable(state))]
    for action in inapplicable[:3]:
        with pytest.raises(InapplicableActionError):
            sim.apply(state, action)


def brute_force_candidates(sim: Simulator, state: State, rng: random.Random) -> list[GroundAction]:
    """A few random well-typed groundings (most are inapplicable)."""
    found = []
    for _ in range(10):
        schema = rng.choice(sim.task.actions)
        found.append(GroundAction(schema.name, tuple(rng.choice(sim.task.objects_of(t)) for _, t in schema.parameters)))
    return found


# --- goals and states ----------------------------------------------------------------------------


def test_goal_and_unmet_goals() -> None:
    sim = ADL_SIM
    assert not sim.goal_reached(sim.initial_state)
    assert sim.unmet_goals(sim.initial_state) == [
        "(exists (?i - item) (and (at ?i vault) (inside ?i crate)))",
        "(forall (?r - room) (or (not (locked ?r)) (lit ?r)))",
    ]
    done = State(
        {("robot-at", "hall"), ("locked", "vault"), ("lit", "vault"), ("at", "k1", "vault"), ("inside", "k1", "crate")}
    )
    assert sim.goal_reached(done) and sim.unmet_goals(done) == []
    assert not sim.goal_reached(done | {("holding", "k1")})
    assert sim.unmet_goals(done | {("holding", "k1")}) == ["(not (holding k1))"]


def test_state_is_a_hashable_set() -> None:
    a = State({("free", "gleft"), ("in-centre", "joint1")})
    b = State([("in-centre", "joint1"), ("free", "gleft")])
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    assert isinstance(a | {("x",)}, frozenset)
    assert str(GroundAction("move-link-to-central", ("link2", "joint3"))) == "(move-link-to-central link2 joint3)"
