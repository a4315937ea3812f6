"""Dynamic batching in the service: a real server on loopback over a tiny random ``step``-format Qwen2.

Concurrent plan requests share generations (the batcher's rounds hold several
rows), each request still streams its own steps, a greedy plan is the one
:func:`gideon_cd.lm.planning.plan` makes alone, a client that leaves takes its row
out, and admission still refuses only beyond the queue.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections import Counter

import httpx
import pytest

from gideon_cd.lm.planning import plan
from gideon_cd.pddl.task import parse_task
from gideon_cd.resources import domain_path, domains_dir
from gideon_cd.service import BackgroundServer, ServiceConfig, create_app
from tests.helpers.tiny_models import save_tiny

EXAMPLES = sorted((domains_dir() / "joint_bar" / "examples").glob("*.pddl"))
SSE = {"Accept": "text/event-stream"}


@pytest.fixture(scope="module")
def step_model(tmp_path_factory):
    from gideon_cd.lm.loading import load_model

    return load_model(save_tiny(tmp_path_factory.mktemp("tiny-step"), prompt_format="step"), device="cpu")


def _request(problem: str, **extra) -> dict:
    return {"domain_name": "joint_bar", "problem": problem, "mode": "state", **extra}


async def _stream(client: httpx.AsyncClient, body: dict) -> tuple[int, list[dict]]:
    """The status and every event of one streamed plan request."""
    async with client.stream("POST", "/v1/plan", json=body, headers=SSE) as r:
        if r.status_code != 200:
            await r.aread()
            return r.status_code, []
        return 200, [json.loads(line[5:]) async for line in r.aiter_lines() if line.startswith("data:")]


async def _burst(url: str, bodies: list[dict]) -> list[tuple[int, list[dict]]]:
    limits = httpx.Limits(max_connections=len(bodies) + 2, max_keepalive_connections=len(bodies) + 2)
    async with httpx.AsyncClient(base_url=url, timeout=60, limits=limits) as client:
        return await asyncio.gather(*(_stream(client, body) for body in bodies))


@pytest.mark.slow
def test_concurrent_requests_share_rounds_and_plan_what_each_plans_alone(step_model):
    problems = [p.read_text() for p in EXAMPLES]
    bodies = [_request(problems[i % len(problems)], max_steps=1 + i % 3) for i in range(7)]
    domain = domain_path("joint_bar").read_text()
    as_streamed = {"shorten": False, "restart_search": False}  # what a stream of events plans (the fallback's too)
    alone = [
        plan(parse_task(domain, b["problem"]), model=step_model, max_steps=b["max_steps"], **as_streamed)
        for b in bodies
    ]
    config = ServiceConfig(max_concurrency=3, queue_size=4, batch_size=3, batch_wait_s=0.05, request_timeout=60)
    with BackgroundServer(create_app(step_model, config)) as srv:
        answers = asyncio.run(_burst(srv.url, bodies))
        health = httpx.get(srv.url + "/health").json()
    assert [status for status, _ in answers] == [200] * len(bodies)  # 7 <= 3 running + 4 queued: none refused
    for (_, events), reference in zip(answers, alone):
        *steps, result = events
        assert result["type"] == "result" and {e["type"] for e in steps} <= {"action"}
        assert [e["action"] for e in steps] == result["actions"]  # each request streamed its own steps
        assert result["actions"] == [str(a) for a in reference.actions]  # greedy: the plan it makes alone
        assert result["status"] == reference.status
    batching = health["batching"]
    assert batching["largest_round"] > 1  # rows of different requests were decoded together
    assert batching["rounds"] < batching["rows_decoded"]
    assert health["requests"]["accepted"] == len(bodies) and health["in_flight"] == 0


def test_a_client_that_leaves_takes_its_row_out_and_the_others_finish(step_model):
    problem = EXAMPLES[0].read_text()
    config = ServiceConfig(max_concurrency=4, queue_size=4, batch_size=4, request_timeout=60)
    with BackgroundServer(create_app(step_model, config)) as srv:

        async def scenario() -> tuple[int, list[dict]]:
            async with httpx.AsyncClient(base_url=srv.url, timeout=60) as client:
                async with client.stream("POST", "/v1/plan", json=_request(problem, max_steps=1000), headers=SSE) as r:
                    other = asyncio.create_task(_stream(client, _request(problem, max_steps=3)))
                    async for line in r.aiter_lines():
                        if line.startswith("data:"):
                            assert json.loads(line[5:])["type"] == "action"
                            break  # leave after the first action
                return await other

        status, events = asyncio.run(scenario())
        assert status == 200 and events[-1]["type"] == "result" and events[-1]["steps"] == len(events) - 1
        deadline = time.monotonic() + 5
        while (health := httpx.get(srv.url + "/health").json())["in_flight"]:
            assert time.monotonic() < deadline, f"the abandoned row still runs: {health}"
            time.sleep(0.05)
    assert health["requests"]["cancelled"] == 1 and health["requests"]["accepted"] == 2


def test_beyond_the_queue_requests_are_still_refused(step_model):
    problem = EXAMPLES[0].read_text()
    config = ServiceConfig(max_concurrency=2, queue_size=1, batch_size=2, request_timeout=60)
    with BackgroundServer(create_app(step_model, config)) as srv:
        answers = asyncio.run(_burst(srv.url, [_request(problem, max_steps=1) for _ in range(6)]))
    statuses = Counter(status for status, _ in answers)
    assert set(statuses) <= {200, 429} and statuses[429] >= 1 and statuses[200] >= 3, statuses
    assert all(events[-1]["type"] == "result" for status, events in answers if status == 200)


def test_batching_stays_on_after_a_request_planned_alone(step_model):
    """A search-mode request is planned by its own thread; the plan requests after it are still batched."""
    problem = EXAMPLES[0].read_text()
    config = ServiceConfig(max_concurrency=3, queue_size=3, batch_size=3, batch_wait_s=0.2, request_timeout=60)
    with BackgroundServer(create_app(step_model, config)) as srv:
        alone = httpx.post(srv.url + "/v1/plan", json=_request(problem, mode="search", max_steps=1, time_limit=2))
        assert alone.status_code == 200, alone.text
        assert httpx.get(srv.url + "/health").json()["batching"]["rounds"] == 0
        answers = asyncio.run(_burst(srv.url, [_request(problem, max_steps=1) for _ in range(3)]))
        batching = httpx.get(srv.url + "/health").json()["batching"]
    assert [status for status, _ in answers] == [200] * 3
    assert batching["largest_round"] > 1


def test_anytime_outside_search_mode_gets_400_from_the_batched_path_too(step_model):
    config = ServiceConfig(max_concurrency=2, queue_size=2, batch_size=2, request_timeout=30)
    with BackgroundServer(create_app(step_model, config)) as srv:
        refused = httpx.post(srv.url + "/v1/plan", json=_request(EXAMPLES[0].read_text(), anytime=True))
        health = httpx.get(srv.url + "/health").json()
    assert refused.status_code == 400
    assert refused.json()["error"]["message"] == "anytime applies to search mode only, not state mode"
    assert health["in_flight"] == 0
