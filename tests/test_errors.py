"""One line per error, its place first: what the CLI prints and the service puts in its answers."""

from __future__ import annotations

import pytest

from gideon_cd.errors import ConfigError, GideonError, InternalError, PDDLError, UnsupportedRequirementError


@pytest.mark.parametrize(
    "where, text",
    [
        ({}, "bad thing"),
        ({"file": "d.pddl"}, "d.pddl: bad thing"),
        ({"file": "d.pddl", "line": 3}, "d.pddl:3: bad thing"),
        ({"file": "d.pddl", "line": 3, "column": 7}, "d.pddl:3:7: bad thing"),
        ({"file": "d.pddl", "column": 7}, "d.pddl: bad thing"),  # a column without a line says nothing
        ({"line": 2, "column": 1}, "<text>:2:1: bad thing"),  # PDDL given as text, not a file
        ({"file": "s.json", "json_path": "$[0].output"}, "s.json: at $[0].output: bad thing"),
        ({"json_path": "$.domain"}, "<text>: at $.domain: bad thing"),
    ],
)
def test_the_place_comes_first(where, text):
    error = GideonError("bad thing", **where)
    assert str(error) == text and error.message == "bad thing"
    assert (error.file, error.line, error.column, error.json_path) == tuple(
        where.get(k) for k in ("file", "line", "column", "json_path")
    )


def test_a_message_over_several_lines_prints_on_one():
    assert str(GideonError("first\nsecond\nthird", file="f")) == "f: first second third"


def test_the_kinds_are_gideon_errors_and_an_internal_error_is_one_too():
    """Code that records failures and carries on catches GideonError; the CLI tells InternalError apart (exit 3)."""
    for kind in (PDDLError, UnsupportedRequirementError, ConfigError, InternalError):
        assert issubclass(kind, GideonError)
    assert issubclass(UnsupportedRequirementError, PDDLError)
    assert str(ConfigError("bad", file="c.json", line=1)) == "c.json:1: bad"
