"""``PlanOptions``: keyword arguments override its fields, and a record plans exactly as the keywords do."""

from __future__ import annotations

import dataclasses

import pytest

import gideon_cd
from gideon_cd.errors import GideonError
from gideon_cd.lm.options import DEFAULT_MAX_NODES, DEFAULT_TIME_LIMIT, PlanOptions
from gideon_cd.resources import domain_path, domains_dir

BLOCKS = domain_path("blocksworld")
EXAMPLES = sorted((domains_dir() / "blocksworld" / "examples").glob("problem_*.pddl"))[:3]


def test_the_record_is_public_frozen_and_has_plans_defaults():
    assert gideon_cd.PlanOptions is PlanOptions and "PlanOptions" in gideon_cd.__all__
    options = PlanOptions()
    assert (
        (options.max_steps, options.temperature, options.time_limit)
        == (200, 0.0, 60.0)
        == (200, 0.0, DEFAULT_TIME_LIMIT)
    )
    assert options.fallback == "builtin" and options.restart_search is None  # the walk hands over to the h_FF search
    assert options.stop_at_goal and options.avoid_loops and options.helpful_pruning and not options.any_domain
    assert options.max_nodes == DEFAULT_MAX_NODES and not options.anytime and options.shorten is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.max_steps = 3  # type: ignore[misc]
    assert hash(options) == hash(PlanOptions())  # usable as a key, its generate dict left out of the hash


def test_keywords_override_fields_and_the_rest_go_to_generate():
    base = PlanOptions(max_steps=50, time_limit=5.0, generate={"top_p": 0.5})
    merged = base.merged({"max_steps": 20, "any_domain": True, "num_beams": 2}, shorten=True)
    assert merged == PlanOptions(
        max_steps=20,
        time_limit=5.0,
        any_domain=True,
        shorten=True,
        restart_search=True,
        generate={"top_p": 0.5, "num_beams": 2},
    )
    assert merged.beams == 2 and base.generate == {"top_p": 0.5}  # the record given is left as it was
    assert base.merged({"generate": {"top_k": 3}}, shorten=False).generate == {"top_k": 3}  # a field like any other


def test_shorten_is_the_calls_default_only_where_nobody_set_it():
    assert PlanOptions().merged({}, shorten=True).shorten is True
    assert PlanOptions().merged({}, shorten=False).shorten is False
    assert PlanOptions(shorten=False).merged({}, shorten=True).shorten is False
    assert PlanOptions(shorten=True).merged({"shorten": False}, shorten=True).shorten is False


def test_restart_search_is_the_calls_default_too_and_a_fallback_must_be_known():
    assert PlanOptions().merged({}, shorten=True).restart_search is True  # plan(): the plan comes whole
    assert PlanOptions().merged({}, shorten=False).restart_search is False  # a stream: the steps sent stay a prefix
    assert PlanOptions(restart_search=False).merged({}, shorten=True).restart_search is False
    with pytest.raises(GideonError, match="fallback must be one of builtin or None, got 'lama'"):
        gideon_cd.plan(BLOCKS, EXAMPLES[0], fallback="lama")


def test_anytime_outside_search_mode_is_refused_by_record_or_keyword():
    problem = EXAMPLES[0]
    message = "anytime applies to search mode only, not state mode"
    with pytest.raises(GideonError, match=message):
        gideon_cd.plan(BLOCKS, problem, options=PlanOptions(anytime=True))
    with pytest.raises(GideonError, match=message):
        gideon_cd.plan(BLOCKS, problem, anytime=True)


@pytest.mark.parametrize(
    "fields",
    [{"max_steps": 7}, {"max_steps": 40, "shorten": False}, {"helpful_pruning": False, "avoid_loops": False}],
    ids=["step-limit", "written", "unpruned"],
)
def test_a_record_plans_as_the_same_keywords_do_on_the_bundled_model(fields):
    for problem in EXAMPLES:
        by_keywords = gideon_cd.plan(BLOCKS, problem, **fields)
        by_record = gideon_cd.plan(BLOCKS, problem, options=PlanOptions(**fields))
        other = PlanOptions(**{k: (not v) if isinstance(v, bool) else 1 for k, v in fields.items()})
        overridden = gideon_cd.plan(BLOCKS, problem, options=other, **fields)  # every field the keywords name
        expected = [str(a) for a in by_keywords.actions]
        assert [str(a) for a in by_record.actions] == expected and by_record.status == by_keywords.status
        assert [str(a) for a in overridden.actions] == expected and overridden.status == by_keywords.status


def test_plan_many_takes_the_record_as_plan_does():
    options = PlanOptions(max_steps=30)
    many = gideon_cd.plan_many([(BLOCKS, p) for p in EXAMPLES], options=options, workers=1)
    alone = [gideon_cd.plan(BLOCKS, p, max_steps=30) for p in EXAMPLES]
    assert [[str(a) for a in r.actions] for r in many] == [[str(a) for a in r.actions] for r in alone]
    streamed = list(gideon_cd.stream_plan_many([(BLOCKS, EXAMPLES[0])], options=options, workers=1))
    assert streamed[-1][1].shortened_from is None  # a stream is not shortened unless asked, as stream_plan
