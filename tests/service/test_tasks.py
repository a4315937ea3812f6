"""A request's domain and problem as a task: text only, bundled domains by name, errors in the request's terms."""

from __future__ import annotations

import pytest

from gideon_cd.errors import GideonError
from gideon_cd.resources import bundled_domains, domain_path
from gideon_cd.service.tasks import client_error_body, load_request_task, resolve_domain

PROBLEM = (domain_path("blocksworld").parent / "examples" / "problem_00001.pddl").read_text()


def test_a_bundled_domain_by_name_and_domain_text_give_the_same_task():
    by_name = load_request_task(None, "blocksworld", PROBLEM)
    by_text = load_request_task(domain_path("blocksworld").read_text(), None, PROBLEM)
    assert (by_name.domain_name, by_name.init, by_name.goal) == (by_text.domain_name, by_text.init, by_text.goal)


def test_an_unknown_bundled_domain_names_the_field_and_the_choices():
    with pytest.raises(GideonError) as err:
        resolve_domain(None, "chess")
    assert err.value.json_path == "$.domain_name"
    assert all(name in err.value.message for name in bundled_domains())


def test_errors_name_the_request_never_a_server_path():
    broken = PROBLEM.replace("(:init", "(:init (on b1", 1)
    with pytest.raises(GideonError) as err:
        load_request_task(None, "blocksworld", broken)
    assert err.value.file == "<problem>" and err.value.line is not None
    undeclared = "(define (problem p) (:domain blocksworld) (:objects a) (:init (flying a)) (:goal (on a a)))"
    with pytest.raises(GideonError) as err:
        load_request_task(None, "blocksworld", undeclared)
    assert str(err.value) == "<problem>:1:64: undeclared predicate 'flying'"


def test_a_path_in_a_field_is_read_as_text_not_opened():
    with pytest.raises(GideonError) as err:
        load_request_task(str(domain_path("blocksworld")), None, PROBLEM)
    assert err.value.file == "<domain>"


def test_the_client_error_body_has_the_one_error_shape():
    body = client_error_body(GideonError("bad", file="<problem>", line=2, column=4))
    assert body["error"]["type"] == "GideonError" and body["error"]["detail"] == "<problem>:2:4: bad"
