"""The state constraint's prefix cache: character tries of the allowed next lines, along real plans.

How the constraint masks tokens with these tries is checked in ``tests/decoding/test_state_constraint.py``;
the rule of what a step allows (loop avoidance, pruning) in ``tests/planners/test_helpful.py``.
"""

from __future__ import annotations

from gideon_cd.decoding.plan_tree import ActionEnd, PlanTree, action_line, build_trie
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.plan_text import read_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import load_task
from gideon_cd.resources import domain_path

BLOCKS = domain_path("blocksworld")
PROBLEM = BLOCKS.parent / "examples" / "problem_00001.pddl"


def sim() -> Simulator:
    return Simulator(load_task(BLOCKS, PROBLEM))


def lines(trie, prefix: str = "") -> set[str]:
    """Every line a trie spells, checked to end in the ActionEnd of its own action."""
    found = set()
    for ch, below in trie.items():
        if isinstance(below, ActionEnd):
            assert ch == "\n" and below.text == action_line(below.action) == prefix + ch
            found.add(below.text)
        else:
            found |= lines(below, prefix + ch)
    return found


def test_a_trie_spells_each_line_once_sharing_prefixes():
    actions = [GroundAction("stack", ("b1", "b2")), GroundAction("stack", ("b1", "b3")), GroundAction("noop", ())]
    trie = build_trie(actions)
    assert lines(trie) == {"(stack b1 b2)\n", "(stack b1 b3)\n", "(noop)\n"}
    assert list(trie) == ["("] and sorted(trie["("]) == ["n", "s"]
    assert action_line(actions[2]) == "(noop)\n" and build_trie([]) == {}


def test_along_a_plan_each_node_allows_the_applicable_lines_and_ends_at_the_goal():
    s = sim()
    plan = read_plan(PROBLEM.with_suffix(".plan")).actions
    tree = PlanTree(s, avoid_loops=False)
    node, state = tree.root, s.initial_state
    for step, action in enumerate(plan):
        assert node.depth == step and not node.goal_reached and not node.must_end
        assert lines(node.trie) == {action_line(a) for a in s.applicable(state)}
        node, state = node.child(action), s.apply(state, action)
        assert node.state == state
    assert node.actions() == plan and node.goal_reached and node.must_end and node.may_end and node.trie == {}
    assert tree.root.child(plan[0]) is tree.root.child(plan[0])  # one node per prefix, shared


def test_the_step_limit_ends_a_plan_and_going_on_past_the_goal_is_allowed_when_asked():
    s = sim()
    plan = read_plan(PROBLEM.with_suffix(".plan")).actions
    limited = PlanTree(s, max_steps=2).root.child(plan[0]).child(plan[1])
    assert limited.must_end and limited.trie == {} and not limited.goal_reached
    node = PlanTree(s, stop_at_goal=False).root
    for action in plan:
        node = node.child(action)
    assert node.goal_reached and node.may_end and not node.must_end and node.trie


def test_loops_back_are_avoided_and_the_root_is_pruned_to_preferred_actions():
    s = sim()
    first = s.applicable(s.initial_state)[0]
    back = [a for a, after in s.successors(s.apply(s.initial_state, first)) if after == s.initial_state]
    assert back, "an undo of the first action exists in blocksworld"
    looped = PlanTree(s, avoid_loops=False).root.child(first)
    avoided = PlanTree(s).root.child(first)
    assert action_line(back[0]) in lines(looped.trie) and action_line(back[0]) not in lines(avoided.trie)
    applicable = s.applicable(s.initial_state)
    pruned = PlanTree(s, preferred={applicable[-1]}).root
    assert lines(pruned.trie) == {action_line(applicable[-1])}
    assert lines(PlanTree(s, preferred={GroundAction("fly", ("b1",))}).root.trie) == {
        action_line(a) for a in applicable
    }  # nothing preferred is allowed: the root keeps what it had
