"""FF's helpful actions as state mode and the no-model walk prune with them, and the h_FF values kept per simulator."""

from __future__ import annotations

import random

from gideon_cd.decoding import plan_tree
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import load_task
from gideon_cd.planners import helpful
from gideon_cd.planners.relaxed import INF, RelaxedTask
from gideon_cd.resources import domain_path, domains_dir


def gripper_sim() -> Simulator:
    return Simulator(load_task(domain_path("gripper"), domains_dir() / "gripper" / "examples" / "problem_00001.pddl"))


def test_a_simulators_recent_evaluations_are_kept_bounded_and_the_same(monkeypatch) -> None:
    monkeypatch.setattr(helpful, "EVALUATIONS_KEPT", 8)
    sim = gripper_sim()
    fresh, rng, state = RelaxedTask(sim), random.Random(0), sim.initial_state
    for _ in range(30):
        got = helpful.evaluation(sim, state)
        assert got == fresh.evaluate(state)
        assert helpful.evaluation(sim, state) is got  # kept, not computed again
        assert len(helpful._EVALUATIONS[sim]) <= 8
        state = sim.apply(state, rng.choice(sim.applicable(state)))


def test_the_ranked_line_is_the_helpful_set_by_change_in_h_ff() -> None:
    sim = gripper_sim()
    rng, state = random.Random(1), sim.initial_state
    for _ in range(20):
        pruned = helpful.helpful_set(sim, state)  # before the ranked line is computed
        ranked = helpful.ranked_helpful(sim, state)
        assert pruned == frozenset(a for _, a in ranked) == helpful.helpful_set(sim, state)
        h = RelaxedTask(sim).evaluate(state)[0]
        for delta, action in ranked:
            assert sim.is_applicable(state, action)
            after = RelaxedTask(sim).evaluate(sim.apply(state, action))[0]
            assert delta == (INF if after == INF else after - h)
        assert [(d, str(a)) for d, a in ranked] == sorted((d, str(a)) for d, a in ranked)
        lowest = helpful.ranked_helpful(sim, state, lowest=True)
        assert lowest and all(d == ranked[0][0] for d, _ in lowest) and set(lowest) <= set(ranked)
        state = sim.apply(state, rng.choice(sim.applicable(state)))


def test_loop_avoidance_then_pruning_each_falls_back() -> None:
    """The one rule of what a step may take, used by the state constraint's tries and the no-model walk."""
    assert plan_tree.allowed_actions is helpful.allowed_actions
    successors = {"a": "s1", "b": "s2", "c": "s3"}
    assert helpful.allowed_actions(successors, {}) == ["a", "b", "c"]
    assert helpful.allowed_actions(successors, {"s1": 1}) == ["b", "c"]  # to a new state while there is one
    assert helpful.allowed_actions(successors, {"s1": 2, "s2": 1, "s3": 1}) == ["b", "c"]  # else the least visited
    assert helpful.allowed_actions(successors, {"s1": 1}, avoid_loops=False) == ["a", "b", "c"]
    assert helpful.allowed_actions(successors, {"s1": 1}, preferred={"c"}) == ["c"]
    assert helpful.allowed_actions(successors, {"s1": 1}, preferred={"a"}) == ["b", "c"]  # pruned to none: kept
    assert helpful.allowed_actions({}, {}) == []
