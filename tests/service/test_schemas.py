"""The service's request bodies and its one error body: strict fields, one domain, plan options, JSON paths.

How the endpoints answer these (400 with a JSON path) is checked in ``tests/service/test_serve.py``.
"""

from __future__ import annotations

import dataclasses

import pytest
from pydantic import ValidationError

from gideon_cd.errors import GideonError
from gideon_cd.lm.options import PlanOptions
from gideon_cd.service.schemas import (
    CompletionRequest,
    PlanRequest,
    ValidateRequest,
    error_body,
    gideon_error_body,
    json_path,
)


def locations(exc: ValidationError) -> list[str]:
    return [json_path(e["loc"]) for e in exc.errors()]


def test_a_plan_request_is_its_plan_options_with_the_servers_time_limit():
    request = PlanRequest(domain_name="joint_bar", problem="(define (problem p))", max_steps=9, anytime=True)
    options = request.plan_options(time_limit=12.5)
    assert isinstance(options, PlanOptions) and options.time_limit == 12.5
    assert (options.max_steps, options.anytime) == (9, True)
    offered = {f.name for f in dataclasses.fields(PlanOptions)} & set(PlanRequest.model_fields)
    assert {"max_steps", "temperature", "anytime", "stop_at_goal", "avoid_loops"} <= offered
    for name in offered - {"time_limit", "max_steps", "anytime"}:  # the request's defaults are the library's
        assert getattr(options, name) == getattr(PlanOptions(), name), name


@pytest.mark.parametrize(
    "body, where",
    [
        ({"problem": "p"}, "$"),  # no domain
        ({"domain": "d", "domain_name": "joint_bar", "problem": "p"}, "$"),  # two
        ({"domain_name": "joint_bar", "problem": "p", "max_steps": True}, "$.max_steps"),  # a bool is no int
        ({"domain_name": "joint_bar", "problem": "p", "max_steps": "5"}, "$.max_steps"),  # nor is a string
        ({"domain_name": "joint_bar", "problem": "p", "max_steps": 0}, "$.max_steps"),
        ({"domain_name": "joint_bar", "problem": "p", "mode": "beam"}, "$.mode"),
        ({"domain_name": "joint_bar", "problem": "p", "state": ["(a)", 3]}, "$.state[1]"),
        ({"domain_name": "joint_bar", "problem": "p", "colour": "red"}, "$.colour"),  # unknown fields refused
    ],
)
def test_bad_plan_requests_are_refused_at_their_json_path(body, where):
    with pytest.raises(ValidationError) as err:
        PlanRequest.model_validate(body)
    assert where in locations(err.value)


def test_a_validate_request_needs_its_plan():
    with pytest.raises(ValidationError) as err:
        ValidateRequest.model_validate({"domain_name": "joint_bar", "problem": "p"})
    assert locations(err.value) == ["$.plan"]


def test_a_completion_takes_one_prompt_ignores_unknown_fields_and_drops_empty_stops():
    one = CompletionRequest.model_validate({"prompt": ["(move"], "user": "me", "stop": ["", ")\n"]})
    assert one.prompt == "(move" and one.stop_strings == [")\n"]
    assert CompletionRequest(prompt="x", stop="END").stop_strings == ["END"]
    assert CompletionRequest(prompt="x").stop_strings == []
    for body in ({"prompt": ["a", "b"]}, {"prompt": "a", "n": 2}, {"prompt": "a", "top_p": 0}):
        with pytest.raises(ValidationError):
            CompletionRequest.model_validate(body)


def test_the_error_body_keeps_the_place_and_drops_what_is_unknown():
    assert error_body("NotFound", "no such model", field=None) == {
        "error": {"type": "NotFound", "message": "no such model"}
    }
    body = gideon_error_body(GideonError("bad token", file="<problem>", line=3, column=9), field="problem")
    assert body == {
        "error": {
            "type": "GideonError",
            "message": "bad token",
            "file": "<problem>",
            "line": 3,
            "column": 9,
            "field": "problem",
            "detail": "<problem>:3:9: bad token",
        }
    }
    assert json_path(("body", "state", 2)) == "$.state[2]" and json_path(()) == "$"
