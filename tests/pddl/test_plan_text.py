"""Plan text: the three spellings of the reference data, comments, cost line, canonical round trip, errors."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gideon_cd.errors import PlanSyntaxError
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.plan_text import _parse_lines, format_plan, parse_plan, parse_plan_with_lark, read_plan
from tests.helpers.paths import CORE_FIXTURES

JB = CORE_FIXTURES / "joint_bar"
FIRST = GroundAction("move-link-to-central", ("link2", "joint3", "joint1", "gright"))


def test_three_spellings_give_the_same_plan() -> None:
    probe = read_plan(JB / "no-macro" / "00001.probe.plan")
    val = read_plan(JB / "no-macro" / "00001.val.plan")
    assert probe.actions == val.actions and probe.actions[0] == FIRST
    lower = parse_plan(format_plan(probe.actions))
    assert lower.actions == probe.actions
    assert "MOVE-LINK-TO-CENTRAL" in (JB / "no-macro" / "00001.probe.plan").read_text()
    assert (JB / "no-macro" / "00001.val.plan").read_text().startswith("0.00100: (")


def test_reference_plans_parse_in_all_spellings(reference_dir: Path) -> None:
    raw = sorted((reference_dir / "no-macro" / "plans-probe-raw").glob("*.plan"))
    assert len(raw) == 100
    for path in raw:
        assert read_plan(path).actions == read_plan(reference_dir / "no-macro" / "plans-val-format" / path.name).actions
    for path in sorted((reference_dir / "macro" / "plans").glob("*.plan")):
        assert read_plan(path).actions


def test_comments_blank_lines_durations_and_cost() -> None:
    text = (
        "; a plan found by hand\n"
        "\n"
        "0.00100: (MOVE-LINK-TO-CENTRAL link2 JOINT3 joint1 gright) [1]\n"
        "   \t\n"
        "(release-links link2 link1 joint1 gleft gright) ; trailing comment\n"
        "1.5: (noop)  [0.5]\r\n"
        "; cost = 3 (unit cost)\n"
    )
    plan = parse_plan(text)
    assert [str(a) for a in plan.actions] == [
        "(move-link-to-central link2 joint3 joint1 gright)",
        "(release-links link2 link1 joint1 gleft gright)",
        "(noop)",
    ]
    assert plan.declared_cost == 3.0
    assert [(s.line, s.column) for s in plan.steps] == [(3, 10), (5, 1), (6, 6)]
    assert parse_plan("(a b)").declared_cost is None
    assert parse_plan("").actions == [] and parse_plan("; nothing\n\n").actions == []


def test_format_plan_is_canonical() -> None:
    assert format_plan([FIRST, "(RELEASE-LINKS A B)"]) == (
        "(move-link-to-central link2 joint3 joint1 gright)\n(release-links a b)\n"
    )
    assert format_plan([]) == ""


NAMES = st.builds(str.__add__, st.sampled_from("abcxyzABQ"), st.text("abz019_-XY", max_size=10))
ACTIONS = st.builds(GroundAction, NAMES.map(str.lower), st.lists(NAMES.map(str.lower), max_size=6).map(tuple))


@settings(max_examples=60)
@given(
    actions=st.lists(ACTIONS, max_size=12),
    spelling=st.sampled_from(["lower", "upper", "val"]),
    cost=st.booleans(),
    comments=st.booleans(),
)
def test_round_trip_in_every_spelling(actions, spelling, cost, comments) -> None:
    canonical = format_plan(actions)
    lines = canonical.splitlines()
    if spelling == "upper":
        lines = [line.upper() for line in lines]
    elif spelling == "val":
        lines = [f"{0.001 + 0.002 * i:.5f}: {line} [1]" for i, line in enumerate(lines)]
    if comments:
        lines = [x for line in lines for x in ("; step", "", line + " ; why")]
    text = "\n".join(lines) + (f"\n; cost = {len(actions)}" if cost else "")
    parsed = parse_plan(text)
    assert parse_plan_with_lark(text) == parsed  # the fast line reader and the grammar agree
    assert parsed.actions == actions
    assert format_plan(parsed.actions) == canonical
    assert parsed.declared_cost == (float(len(actions)) if cost else None)


@pytest.mark.parametrize(
    "text,line,column,message",
    [
        ("(a b)\n(c d\n", 2, 5, "is a ')' missing?"),
        ("(a b)\n  x (c)\n", 2, 3, "unexpected 'x'"),
        ("(a b))\n", 1, 6, "unexpected ')'"),
        ("(a (b))\n", 1, 4, "unexpected '('"),
        ("0.001 (a b)\n", 1, 7, "unexpected '('"),
        ("(a b) (c d)\n", 1, 7, "unexpected '('"),
        ("(a b)\n\n(c d) extra\n", 3, 7, "unexpected 'extra'"),
        ("(a b)\n(c $)\n", 2, 4, "unexpected character '$'"),
    ],
)
def test_syntax_errors_have_line_and_column(text, line, column, message) -> None:
    with pytest.raises(PlanSyntaxError) as info:
        parse_plan(text)
    err = info.value
    assert (err.file, err.line, err.column) == ("<plan>", line, column)
    assert message in err.message and "\n" not in str(err)


def test_plan_files(tmp_path) -> None:
    (tmp_path / "p.plan").write_text("(a b)\n(c\n")
    with pytest.raises(PlanSyntaxError) as info:
        read_plan(tmp_path / "p.plan")
    assert str(info.value).startswith(f"{tmp_path / 'p.plan'}:2:3: ")
    with pytest.raises(PlanSyntaxError, match="plan file not found"):
        read_plan(tmp_path / "missing.plan")
    (tmp_path / "bin.plan").write_bytes(b"\x00\x01\x02")
    with pytest.raises(PlanSyntaxError, match="binary"):
        read_plan(str(tmp_path / "bin.plan"))
    (tmp_path / "latin.plan").write_bytes(b"(caf\xe9)\n")
    with pytest.raises(PlanSyntaxError, match="UTF-8"):
        read_plan(tmp_path / "latin.plan")


FRAGMENTS = st.sampled_from(
    ["(", ")", " ", "\t", "a", "B-1", "x_y", "0.001", ":", "[1]", "[0.5]", ";", "; cost = 3", "cost", "=", "\r", "\n"]
)


@settings(max_examples=300)
@given(st.lists(FRAGMENTS, max_size=30).map("".join))
def test_line_reader_agrees_with_the_grammar(text) -> None:
    """The fast line reader either defers to lark or gives exactly lark's result."""
    fast = _parse_lines(text)
    if fast is None:
        return
    assert parse_plan_with_lark(text) == fast
