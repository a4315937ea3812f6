"""Every plan option a client may set reaches the planner over HTTP as it does in the CLI and the library.

A real server on loopback over the bundled model (lite runtime): a made-up domain that no
model was trained on is refused, and planned once the request says ``any_domain``, on the
batched path (state mode) and on the request's own path (search mode).
"""

from __future__ import annotations

import dataclasses

import httpx
import pytest

from gideon_cd.lm.options import PlanOptions
from gideon_cd.pddl.plan_text import parse_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import parse_task
from gideon_cd.pddl.validate import replay
from gideon_cd.service import BackgroundServer, ServiceConfig, create_app
from gideon_cd.service.schemas import PlanRequest

# A domain made up for this test: lamps switched on one by one, with a fuse that must be set first.
LAMPS_DOMAIN = """(define (domain lamp-room)
  (:requirements :strips :typing)
  (:types lamp)
  (:predicates (off ?l - lamp) (lit ?l - lamp) (fuse-set))
  (:action set-fuse :parameters () :precondition (not (fuse-set)) :effect (fuse-set))
  (:action switch-on :parameters (?l - lamp)
    :precondition (and (fuse-set) (off ?l))
    :effect (and (lit ?l) (not (off ?l))))
  (:action switch-off :parameters (?l - lamp) :precondition (lit ?l) :effect (and (off ?l) (not (lit ?l)))))
"""
LAMPS_PROBLEM = """(define (problem three-lamps) (:domain lamp-room)
  (:objects a b c - lamp)
  (:init (off a) (off b) (off c))
  (:goal (and (lit a) (lit b) (lit c))))
"""
LIMITS = ServiceConfig(max_concurrency=2, queue_size=4, request_timeout=60.0)
SSE = {"Accept": "text/event-stream"}


@pytest.fixture(scope="module")
def client():
    from gideon_cd.lm.lite import load_lite_model

    server = BackgroundServer(create_app(load_lite_model(), LIMITS))
    with server as srv, httpx.Client(base_url=srv.url, timeout=90) as c:
        yield c


def _solves_the_lamps(body: dict) -> bool:
    task = parse_task(LAMPS_DOMAIN, LAMPS_PROBLEM)
    return body["status"] == "solved" and replay(Simulator(task), parse_plan(body["plan"]).actions).valid


def test_every_plan_option_but_generate_is_a_request_field():
    """``generate`` (``model.generate`` options) is the one option a client may not send."""
    options = {f.name for f in dataclasses.fields(PlanOptions)}
    assert options - set(PlanRequest.model_fields) == {"generate"}


def test_request_fields_map_onto_plan_options_by_name():
    request = PlanRequest(
        domain=LAMPS_DOMAIN,
        problem=LAMPS_PROBLEM,
        max_steps=9,
        any_domain=True,
        avoid_loops=False,
        stop_at_goal=False,
        helpful_pruning=False,
        max_nodes=5,
        max_grounding=1000,
        time_limit=50,
    )
    expected = PlanOptions(
        max_steps=9,
        time_limit=3.0,
        any_domain=True,
        avoid_loops=False,
        stop_at_goal=False,
        helpful_pruning=False,
        max_nodes=5,
        max_grounding=1000,
    )
    assert request.plan_options(time_limit=3.0) == expected  # the time limit is the server's cap of the request's


def test_a_request_has_the_libraries_default_time_limit_and_fallback():
    request = PlanRequest(domain=LAMPS_DOMAIN, problem=LAMPS_PROBLEM)
    assert request.time_limit == PlanOptions().time_limit == 60.0 and request.fallback == "builtin"
    assert "default 60" in PlanRequest.model_json_schema()["properties"]["time_limit"]["description"]
    assert request.plan_options(time_limit=60.0).fallback == "builtin"


@pytest.mark.slow  # a server over the bundled model
@pytest.mark.parametrize("mode", ["state", "search"])  # the batched path, and the request's own
def test_any_domain_true_plans_a_made_up_domain_over_http(client, mode):
    request = {"domain": LAMPS_DOMAIN, "problem": LAMPS_PROBLEM, "mode": mode, "max_steps": 20}
    refused = client.post("/v1/plan", json=request)
    assert refused.status_code == 400 and refused.json()["error"]["type"] == "UnknownDomainError"
    assert "any_domain" in refused.json()["error"]["message"]
    planned = client.post("/v1/plan", json={**request, "any_domain": True})
    assert planned.status_code == 200, planned.text
    assert _solves_the_lamps(planned.json())


@pytest.mark.slow  # a server over the bundled model
def test_plan_options_reach_the_planner_over_http_as_in_the_library(client):
    """Each option changes what the server does as it changes what ``plan()`` does."""
    from gideon_cd.lm.planning import plan

    request = {"domain": LAMPS_DOMAIN, "problem": LAMPS_PROBLEM, "any_domain": True}
    small = client.post("/v1/plan", json={**request, "max_grounding": 1})  # the prompt's helpful line grounds it
    assert small.status_code == 400 and "max_grounding" in small.json()["error"]["message"]
    over = client.post("/v1/plan", json={**request, "max_grounding": LIMITS.max_grounding_limit + 1})
    assert over.status_code == 400 and over.json()["error"]["json_path"] == "$.max_grounding"
    search = {**request, "mode": "search"}
    onward = client.post("/v1/plan", json={**search, "stop_at_goal": False})
    assert onward.status_code == 400 and "stop_at_goal=False" in onward.json()["error"]["message"]
    assert client.post("/v1/plan", json={**search, "max_nodes": 0}).json()["status"] == "node-limit"
    short = client.post("/v1/plan", json={**request, "max_steps": 2, "shorten": False, "fallback": None})
    assert short.status_code == 200 and short.json()["status"] == "step-limit"
    task = parse_task(LAMPS_DOMAIN, LAMPS_PROBLEM)
    library = plan(task, None, options=PlanOptions(max_steps=2, any_domain=True, shorten=False, fallback=None))
    assert short.json()["actions"] == [str(a) for a in library.actions] and len(library.actions) == 2
    finished = client.post("/v1/plan", json={**request, "max_steps": 2, "shorten": False})  # the default fallback
    assert _solves_the_lamps(finished.json()) and finished.json()["found_by"] == "model+search"
    alone = plan(task, None, options=PlanOptions(max_steps=2, any_domain=True, shorten=False))
    assert finished.json()["actions"] == [str(a) for a in alone.actions] and alone.found_by == "model+search"
    assert finished.json()["actions"][:2] == short.json()["actions"]  # the model's walk, then the search's steps
    bad = client.post("/v1/plan", json={**request, "fallback": "lama"})
    assert bad.status_code == 400 and bad.json()["error"]["json_path"] == "$.fallback"


@pytest.mark.slow  # a server over the bundled model
def test_the_search_steps_stream_after_the_models_and_health_names_the_default_time_limit(client):
    """Server-sent events (the batched path): the walk's steps, then the search's, then the result they make."""
    import json

    assert client.get("/health").json()["default_time_limit_s"] == 60.0  # the library's, under --request-timeout
    request = {"domain": LAMPS_DOMAIN, "problem": LAMPS_PROBLEM, "any_domain": True, "max_steps": 2}
    with client.stream("POST", "/v1/plan", json=request, headers=SSE) as response:
        events = [json.loads(line[len("data:") :]) for line in response.iter_lines() if line.startswith("data:")]
    actions, result = [e["action"] for e in events if e["type"] == "action"], events[-1]
    assert result["type"] == "result" and result["found_by"] == "model+search" and _solves_the_lamps(result)
    assert actions == result["actions"] and result["search_steps"] == len(actions) - 2  # a stream's result: as sent
