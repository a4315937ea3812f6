"""The simulator's small first-order language: names and indices, free variables, conjuncts, PDDL text."""

from __future__ import annotations

import pytest

from gideon_cd.pddl.logic import (
    TRUE,
    And,
    Atom,
    Equals,
    GroundAction,
    Not,
    Or,
    Quantified,
    conjuncts,
    format_atom,
    format_formula,
    free_variables,
    is_variable,
    name_index,
)


@pytest.mark.parametrize(
    "name, split",
    [
        ("obj12", ("obj", 12)),
        ("room", ("room", None)),
        ("b2b7", ("b2b", 7)),
        ("angle0", ("angle", 0)),
        ("42", ("", 42)),
    ],
)
def test_a_name_is_its_stem_and_trailing_index(name, split):
    assert name_index(name) == split


def test_variables_and_free_variables_under_quantifiers():
    assert is_variable("?x") and not is_variable("x?")
    on = Atom("on", ("?x", "?y"))
    assert on.variables() == {"?x", "?y"} and on.ground({"?x": "a"}) == ("on", "a", "?y")
    formula = And((on, Quantified("forall", (("?y", "block"),), Or((Atom("clear", ("?y",)), Equals("?y", "?z"))))))
    assert free_variables(formula) == {"?x", "?y", "?z"}  # ?y is free in the first conjunct, bound in the second
    assert free_variables(formula.parts[1]) == {"?z"}
    assert free_variables(Not(Equals("?a", "b1"))) == {"?a"} and free_variables(TRUE) == frozenset()


def test_conjuncts_flatten_nested_ands_only():
    a, b, c = (Atom(p, ()) for p in "abc")
    assert conjuncts(And((a, And((b, And(()))), Or((c,))))) == [a, b, Or((c,))]
    assert conjuncts(a) == [a] and conjuncts(TRUE) == []


def test_pddl_text_with_a_binding_and_ground_actions_in_canonical_form():
    formula = Quantified("exists", (("?b", "block"),), And((Atom("on", ("?b", "?t")), Not(Equals("?b", "?t")))))
    assert format_formula(formula) == "(exists (?b - block) (and (on ?b ?t) (not (= ?b ?t))))"
    assert format_formula(formula, {"?t": "b1"}) == "(exists (?b - block) (and (on ?b b1) (not (= ?b b1))))"
    assert format_atom(("handempty",)) == "(handempty)"
    actions = [
        GroundAction("stack", ("b2", "b1")),
        GroundAction("pick-up", ("b3",)),
        GroundAction("stack", ("b1", "b2")),
    ]
    assert [str(a) for a in sorted(actions)] == ["(pick-up b3)", "(stack b1 b2)", "(stack b2 b1)"]
    assert GroundAction("stack", ("b2", "b1")) == actions[0] and len(set(actions + actions)) == 3
