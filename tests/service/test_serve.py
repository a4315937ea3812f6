"""The planning service, end to end: a real uvicorn server on a loopback port, a tiny random Qwen2, httpx.

With random weights the plans are arbitrary, but state-constrained decoding
makes every step executable, which is what these tests check: streaming
order, replanning from a mid-plan state, limits, queueing, cancellation.
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import subprocess
import sys
import time
from collections import Counter

import httpx
import pytest

from gideon_cd.pddl.plan_text import parse_plan
from gideon_cd.pddl.simulator import Simulator, State
from gideon_cd.pddl.task import load_task
from gideon_cd.pddl.validate import replay
from gideon_cd.resources import domain_path, domains_dir
from gideon_cd.service import BackgroundServer, ServiceConfig, create_app
from gideon_cd.service.concurrency import Admission, Overloaded, Worker

EXAMPLES = domains_dir() / "joint_bar" / "examples"
PROBLEM = (EXAMPLES / "problem_00001.pddl").read_text()
REFERENCE_PLAN = (EXAMPLES / "problem_00001.plan").read_text()
SSE = {"Accept": "text/event-stream"}
LIMITS = ServiceConfig(max_concurrency=1, queue_size=2, request_timeout=30.0, max_body_bytes=64 * 1024)


@pytest.fixture(scope="module")
def server(loaded):
    with BackgroundServer(create_app(loaded, LIMITS)) as srv:
        yield srv


@pytest.fixture()
def client(server):
    with httpx.Client(base_url=server.url, timeout=60) as c:
        yield c
        _wait_idle(c)


def _wait_idle(client: httpx.Client, within_s: float = 10.0) -> dict:
    """The health report once nothing runs or waits (fails the test after ``within_s``)."""
    deadline = time.monotonic() + within_s
    while True:
        health = client.get("/health").json()
        if health["in_flight"] == 0 and health["queued"] == 0:
            return health
        assert time.monotonic() < deadline, f"server still busy: {health}"
        time.sleep(0.02)


def _events(response: httpx.Response):
    """(receive time, event JSON) for each ``data:`` line of a server-sent event stream."""
    for line in response.iter_lines():
        if line.startswith("data:"):
            yield time.time(), json.loads(line[len("data:") :])


def _plan_request(**extra) -> dict:
    return {"domain_name": "joint_bar", "problem": PROBLEM, "mode": "state", **extra}


def _executable_from(state: State | None, actions: list[str]) -> tuple[bool, bool]:
    """(every step executable, goal reached) when ``actions`` run from ``state`` (default: initial)."""
    sim = Simulator(load_task(domain_path("joint_bar"), EXAMPLES / "problem_00001.pddl"))
    report = replay(sim, parse_plan("".join(a + "\n" for a in actions)).actions if actions else [], state)
    return report.executable_steps == len(actions), report.goal_reached


# ---------------------------------------------------------------- info endpoints


def test_health_and_models_describe_the_server(client, loaded, model_dir):
    health = client.get("/health").json()
    assert health["status"] == "ok"
    assert health["max_concurrency"] == 1 and health["queue_size"] == 2
    assert health["in_flight"] == 0
    models = client.get("/v1/models").json()
    assert models["object"] == "list"
    assert models["data"][0]["id"] == health["model"] == model_dir.name  # a name, not the server's path
    assert models["data"][0]["prompt_format"] == loaded.prompt_format


# ---------------------------------------------------------------- planning


def test_json_plan_is_executable_and_reports_itself(client):
    walk = _plan_request(max_steps=3, fallback=None)  # the model alone: the step limit bounds the plan
    r = client.post("/v1/plan", json=walk, headers={"Accept": "application/json"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["status"] in {"solved", "dead-end", "step-limit", "timeout"}
    assert 0 < body["steps"] <= 3
    assert body["plan"] == "".join(a + "\n" for a in body["actions"])
    executable, reached = _executable_from(None, body["actions"])
    assert executable
    assert body["valid"] == reached == (body["status"] == "solved")
    assert body["report"]["executable_steps"] == body["steps"]
    assert body["from_state"] == "problem"


def test_streamed_plan_sends_actions_before_the_plan_is_complete(client):
    t0 = time.time()
    with client.stream("POST", "/v1/plan", json=_plan_request(max_steps=6), headers=SSE) as r:
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("text/event-stream")
        events = list(_events(r))
    kinds = [e["type"] for _, e in events]
    assert kinds[-1] == "result" and set(kinds[:-1]) == {"action"} and len(kinds) >= 3
    (first_seen, first), (_, result) = events[0], events[-1]
    # the first action reached the client before the server had finished generating
    assert t0 < first_seen < result["time"]
    assert first["index"] == 0 and first["elapsed_s"] < result["total_time_s"]
    assert [e["action"] for _, e in events[:-1]] == result["actions"]
    assert [e["index"] for _, e in events[:-1]] == list(range(len(result["actions"])))
    assert _executable_from(None, result["actions"])[0]


TIMINGS = ("elapsed_s", "time_to_first_action_s", "total_time_s", "action_times_s")


def _untimed(record: dict) -> dict:
    return {k: v for k, v in record.items() if k not in TIMINGS}


def test_cli_json_and_the_service_describe_a_plan_with_the_same_dict(client, model_dir, capsys):
    """One serialiser: ``gideon-cd plan --json`` and ``POST /v1/plan`` (JSON and SSE) give one shape, one content."""
    from gideon_cd.cli import main

    problem = str(EXAMPLES / "problem_00001.pddl")
    main(["plan", str(domain_path("joint_bar")), problem, "--model", str(model_dir), "--max-steps", "3", "--json"])
    *cli_steps, cli_result = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert cli_result.pop("type") == "result" and {s.pop("type") for s in cli_steps} == {"action"}
    served = client.post("/v1/plan", json=_plan_request(max_steps=3, shorten=False)).json()  # as the stream: whole
    with client.stream("POST", "/v1/plan", json=_plan_request(max_steps=3), headers=SSE) as r:
        *events, last = [e for _, e in _events(r)]
    for record in (*events, last):
        assert record.pop("type") in ("action", "result") and record.pop("time") > 0
    assert served.keys() == last.keys() == cli_result.keys()
    assert _untimed(served) == _untimed(last) == _untimed(cli_result)  # greedy: the same plan, described alike
    assert cli_result["steps"] == len(cli_result["action_times_s"]) == len(served["action_times_s"]) > 0
    assert [_untimed(e) for e in events] == [_untimed(s) for s in cli_steps]
    assert events[0].keys() == cli_steps[0].keys()


TOWER = """(define (problem rebuild) (:domain blocksworld) (:objects b1 b2 b3 b4 b5 b6)
  (:init (handempty) (ontable b1) (on b5 b1) (clear b5) (ontable b2) (on b6 b2) (on b3 b6) (on b4 b3) (clear b4))
  (:goal (and (on b4 b3) (on b1 b4) (on b2 b1) (on b5 b2))))"""


def test_a_json_answer_is_shortened_and_a_streams_result_holds_the_steps_it_sent():
    """The bundled model's steps on this tower hold a detour: plan() leaves it out, stream_plan() does not."""
    from gideon_cd.lm.lite import load_lite_model

    request = {"domain_name": "blocksworld", "problem": TOWER, "max_steps": 300, "fallback": None}  # the model alone
    server = BackgroundServer(create_app(load_lite_model(), LIMITS))
    with server as srv, httpx.Client(base_url=srv.url, timeout=60) as c:
        whole = c.post("/v1/plan", json=request).json()
        with c.stream("POST", "/v1/plan", json=request, headers=SSE) as r:
            *steps, result = [e for _, e in _events(r)]
        with c.stream("POST", "/v1/plan", json={**request, "shorten": True}, headers=SSE) as r:
            *steps_again, shortened = [e for _, e in _events(r)]
    sent = [e["action"] for e in steps]
    assert result["actions"] == sent and result["shortened_from"] is None
    assert whole["valid"] and whole["shortened_from"] == len(sent) and whole["steps"] < len(sent)
    assert [e["action"] for e in steps_again] == sent and shortened["actions"] == whole["actions"]


def test_replanning_from_a_mid_plan_state(client):
    sim = Simulator(load_task(domain_path("joint_bar"), EXAMPLES / "problem_00001.pddl"))
    prefix = parse_plan(REFERENCE_PLAN).actions[:6]
    state = sim.initial_state
    for action in prefix:
        state = sim.apply(state, action)
    assert not sim.goal_reached(state) and state != sim.initial_state
    atoms = [f"({' '.join(atom)})" for atom in sorted(state)]
    # generous in steps, bounded in time: a random model wanders, and CPU time is scarce
    r = client.post("/v1/plan", json=_plan_request(state=atoms, max_steps=50, time_limit=6))
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["from_state"] == "given"
    executable, reached = _executable_from(state, body["actions"])
    assert executable, "the plan must run from the given state"
    assert body["report"]["executable_steps"] == body["steps"]
    assert body["valid"] == reached
    if body["status"] == "solved":
        assert reached
    # the same plan from the problem's initial state is a different story: the server really used the state
    v = client.post(
        "/v1/validate", json={"domain_name": "joint_bar", "problem": PROBLEM, "plan": body["plan"], "state": atoms}
    )
    assert v.status_code == 200 and v.json()["executable_steps"] == body["steps"]


def test_replanning_state_may_omit_static_facts(client):
    task = load_task(domain_path("joint_bar"), EXAMPLES / "problem_00001.pddl")
    fluent = [f"({' '.join(a)})" for a in sorted(task.init) if a[0] not in task.static_predicates]
    r = client.post("/v1/plan", json=_plan_request(state=fluent, max_steps=1))
    assert r.status_code == 200, r.text
    assert _executable_from(None, r.json()["actions"])[0]  # same state as the problem's initial one


def test_time_limit_ends_a_long_generation(client):
    t0 = time.monotonic()
    r = client.post("/v1/plan", json=_plan_request(max_steps=1000, time_limit=0.5))
    assert r.status_code == 200, r.text
    assert r.json()["status"] in {"timeout", "solved", "dead-end"}
    assert time.monotonic() - t0 < 5


# ---------------------------------------------------------------- bad input


def test_bad_pddl_gets_400_with_its_location(client):
    broken = PROBLEM.replace("(:init", "(:init (", 1)
    r = client.post("/v1/plan", json=_plan_request(problem=broken))
    assert r.status_code == 400
    error = r.json()["error"]
    assert error["type"] == "PDDLError" and error["file"] == "<problem>"
    line = next(i for i, text in enumerate(broken.splitlines(), 1) if "(:init (" in text)
    assert error["line"] in (line, line + 1) and error["column"] >= 1

    domain = domain_path("joint_bar").read_text().replace("(:action", "(:action (", 1)
    r = client.post("/v1/validate", json={"domain": domain, "problem": PROBLEM, "plan": REFERENCE_PLAN})
    assert r.status_code == 400 and r.json()["error"]["file"] == "<domain>" and r.json()["error"]["line"] > 1


@pytest.mark.parametrize(
    ("body", "path"),
    [
        ({"domain_name": "joint_bar", "problem": PROBLEM, "max_steps": "many"}, "$.max_steps"),
        ({"domain_name": "joint_bar", "problem": PROBLEM, "mode": "psychic"}, "$.mode"),
        ({"domain_name": "joint_bar", "problem": PROBLEM, "max_steps": 10**6}, "$.max_steps"),
        ({"domain_name": "no_such_domain", "problem": PROBLEM}, "$.domain_name"),
        (_plan_request(state=["(in-centre joint1)", "(flying pig)"]), "$.state[1]"),
        (_plan_request(state=["(in-centre nowhere)"]), "$.state[0]"),
        ({"problem": PROBLEM}, "$"),
        (_plan_request(mode="search", anytime="maybe"), "$.anytime"),
    ],
)
def test_bad_request_fields_get_400_with_a_json_path(client, body, path):
    r = client.post("/v1/plan", json=body)
    assert r.status_code == 400, r.text
    assert r.json()["error"]["json_path"] == path


def test_anytime_search_request_reports_every_plan_it_found(client):
    r = client.post("/v1/plan", json=_plan_request(mode="search", anytime=True, time_limit=1, max_steps=20))
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["status"] in {"solved", "timeout"} and body["search"]["anytime"]
    lengths = [i["steps"] for i in body["search"]["improvements"]]
    assert lengths == sorted(set(lengths), reverse=True)
    assert body["valid"] == (body["status"] == "solved") == bool(lengths)
    assert body["steps"] == (lengths[-1] if lengths else 0)


def test_anytime_outside_search_mode_gets_400(client):
    r = client.post("/v1/plan", json=_plan_request(anytime=True))
    assert r.status_code == 400
    assert r.json()["error"]["message"] == "anytime applies to search mode only, not state mode"


def test_request_text_is_never_read_as_a_server_path(client):
    path = str(EXAMPLES / "problem_00001.pddl")  # a real file on the server
    r = client.post("/v1/plan", json=_plan_request(problem=path))
    assert r.status_code == 400 and r.json()["error"]["file"] == "<problem>"
    r = client.post("/v1/validate", json={"domain": str(domain_path("joint_bar")), "problem": PROBLEM, "plan": ""})
    assert r.status_code == 400 and r.json()["error"]["file"] == "<domain>"
    plan_path = str(EXAMPLES / "problem_00001.plan")
    r = client.post("/v1/validate", json={"domain_name": "joint_bar", "problem": PROBLEM, "plan": plan_path})
    assert r.status_code == 400 and r.json()["error"]["type"] == "PlanSyntaxError"
    empty = client.post("/v1/validate", json={"domain_name": "joint_bar", "problem": PROBLEM, "plan": ""})
    assert empty.status_code == 200 and empty.json()["plan_length"] == 0 and not empty.json()["valid"]


def test_invalid_json_gets_400(client):
    r = client.post("/v1/plan", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 400


def test_oversized_bodies_get_413_declared_or_chunked(client):
    big = _plan_request(problem=PROBLEM + ";" + "x" * (LIMITS.max_body_bytes + 10))
    r = client.post("/v1/plan", json=big)
    assert r.status_code == 413 and "limit" in r.json()["error"]["message"]

    def chunks():  # no Content-Length: the server must count
        data = json.dumps(big).encode()
        for i in range(0, len(data), 8192):
            yield data[i : i + 8192]

    r = client.post("/v1/plan", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413
    assert client.get("/health").status_code == 200


# ---------------------------------------------------------------- validation


def test_validate_reports_valid_and_invalid_plans(client):
    ok = client.post("/v1/validate", json={"domain_name": "joint_bar", "problem": PROBLEM, "plan": REFERENCE_PLAN})
    assert ok.status_code == 200
    assert ok.json()["valid"] and ok.json()["plan_length"] == len(parse_plan(REFERENCE_PLAN).actions)
    lines = REFERENCE_PLAN.splitlines()
    swapped = "\n".join([lines[1], lines[0], *lines[2:]])
    bad = client.post("/v1/validate", json={"domain_name": "joint_bar", "problem": PROBLEM, "plan": swapped})
    assert bad.status_code == 200
    assert not bad.json()["valid"] and bad.json()["failure"]["step"] == 1
    syntax = client.post("/v1/validate", json={"domain_name": "joint_bar", "problem": PROBLEM, "plan": "(a b\n(c)"})
    assert syntax.status_code == 400
    assert syntax.json()["error"]["type"] == "PlanSyntaxError" and syntax.json()["error"]["line"] == 1


# ---------------------------------------------------------------- OpenAI-compatible completions


def test_completions_streamed_and_not_agree(client, model_dir):
    request = {"model": model_dir.name, "prompt": "(define (problem", "max_tokens": 12, "temperature": 0}
    whole = client.post("/v1/completions", json=request)
    assert whole.status_code == 200, whole.text
    body = whole.json()
    assert body["object"] == "text_completion" and body["model"] == model_dir.name
    choice = body["choices"][0]
    assert choice["finish_reason"] in {"stop", "length"}
    assert body["usage"]["completion_tokens"] <= 12
    assert body["usage"]["total_tokens"] == body["usage"]["prompt_tokens"] + body["usage"]["completion_tokens"]

    pieces, finish, done = [], None, False
    with client.stream("POST", "/v1/completions", json={**request, "stream": True}) as r:
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
        for line in r.iter_lines():
            if not line.startswith("data:"):
                continue
            data = line[len("data:") :].strip()
            if data == "[DONE]":
                done = True
                continue
            assert not done, "nothing may follow [DONE]"
            chunk = json.loads(data)
            assert chunk["object"] == "text_completion" and chunk["id"].startswith("cmpl-")
            pieces.append(chunk["choices"][0]["text"])
            finish = chunk["choices"][0]["finish_reason"] or finish
    assert done and finish == choice["finish_reason"]
    assert "".join(pieces) == choice["text"]  # greedy decoding: same text either way


def test_completions_honour_stop_strings(client):
    request = {"prompt": "(define (problem", "max_tokens": 40, "temperature": 0}
    text = client.post("/v1/completions", json=request).json()["choices"][0]["text"]
    if len(text) < 4:
        pytest.skip("the random model produced too little text to cut")
    stop = text[2:4]
    cut = client.post("/v1/completions", json={**request, "stop": [stop]}).json()["choices"][0]
    assert cut["text"] == text[: text.index(stop)] and cut["finish_reason"] == "stop"


# ---------------------------------------------------------------- load, cancellation, failures


def test_fifty_concurrent_requests_get_an_answer_each(server, client):
    before = client.get("/health").json()["requests"]

    async def burst() -> list[httpx.Response]:
        limits = httpx.Limits(max_connections=60, max_keepalive_connections=60)
        async with httpx.AsyncClient(base_url=server.url, timeout=60, limits=limits) as ac:
            return await asyncio.gather(*(ac.post("/v1/plan", json=_plan_request(max_steps=1)) for _ in range(50)))

    t0 = time.monotonic()
    responses = asyncio.run(burst())
    assert len(responses) == 50
    statuses = Counter(r.status_code for r in responses)
    assert set(statuses) <= {200, 429, 503}, statuses
    assert statuses[200] >= 1 + LIMITS.queue_size and statuses[429] >= 1, statuses
    assert all(r.json()["status"] for r in responses if r.status_code == 200)
    assert all(r.headers.get("retry-after") for r in responses if r.status_code != 200)
    assert time.monotonic() - t0 < 30
    after = _wait_idle(client)["requests"]
    assert (after["accepted"] - before["accepted"]) + (after["rejected"] - before["rejected"]) == 50


def test_disconnect_cancels_the_generation_and_a_queued_request(client):
    before = client.get("/health").json()["requests"]
    with client.stream("POST", "/v1/plan", json=_plan_request(max_steps=1000), headers=SSE) as r:
        events = _events(r)  # kept alive: a closed iterator would close the stream
        assert next(events)[1]["type"] == "action"
        with pytest.raises(httpx.TimeoutException):  # gives up while waiting in the queue
            client.post("/v1/plan", json=_plan_request(max_steps=1000), timeout=0.5)
        health = client.get("/health").json()
        assert health["in_flight"] == 1 and health["requests"]["cancelled"] == before["cancelled"]
        assert next(events)[1]["type"] == "action"  # still streaming
    t0 = time.monotonic()
    after = _wait_idle(client, within_s=5)["requests"]
    assert time.monotonic() - t0 < 5
    assert after["cancelled"] == before["cancelled"] + 2
    assert after["accepted"] == before["accepted"] + 1  # the queued one never started generating


def test_internal_error_gets_500_and_the_server_keeps_serving(loaded):
    def broken_planner(*args, **kwargs):
        raise RuntimeError("planner exploded")
        yield  # a generator, like stream_plan

    with BackgroundServer(create_app(loaded, LIMITS, stream_plan=broken_planner)) as srv:
        with httpx.Client(base_url=srv.url, timeout=30) as c:
            for headers in ({}, SSE):
                r = c.post("/v1/plan", json=_plan_request(), headers=headers)
                assert r.status_code == 500
                assert "planner exploded" in r.json()["error"]["message"]
            assert c.get("/health").json()["in_flight"] == 0  # same keep-alive connection still works
            assert c.post("/v1/completions", json={"prompt": "(", "max_tokens": 2}).status_code == 200


def test_a_crash_inside_real_generation_gets_500_not_400(loaded):
    from gideon_cd.lm.planning import stream_plan

    def boom(input_ids, scores):
        raise RuntimeError("processor exploded")

    def crashing_generation(*args, **kwargs):  # the real planner, whose generate() fails inside
        return stream_plan(*args, logits_processor=[boom], **kwargs)

    with BackgroundServer(create_app(loaded, LIMITS, stream_plan=crashing_generation)) as srv:
        with httpx.Client(base_url=srv.url, timeout=30) as c:
            for headers in ({}, SSE):  # fails before the first action: a plain error response either way
                r = c.post("/v1/plan", json=_plan_request(), headers=headers)
                assert r.status_code == 500, r.text
                assert r.json()["error"]["type"] == "InternalError"
                assert "processor exploded" in r.json()["error"]["message"]
            assert c.post("/v1/plan", json=_plan_request(problem="(define")).status_code == 400  # still the user's


def test_failure_mid_stream_ends_the_stream_with_an_error_event(loaded):
    from gideon_cd.lm.planning import PlannedStep
    from gideon_cd.pddl.logic import GroundAction

    def fails_after_one_step(*args, **kwargs):
        yield PlannedStep(0, GroundAction("take-links-to-move", ("link2", "link1", "joint1", "gleft", "gright")), 0.0)
        raise RuntimeError("lost the model")

    with BackgroundServer(create_app(loaded, LIMITS, stream_plan=fails_after_one_step)) as srv:
        with httpx.Client(base_url=srv.url, timeout=30) as c:
            with c.stream("POST", "/v1/plan", json=_plan_request(), headers=SSE) as r:
                assert r.status_code == 200  # the headers went out with the first action
                kinds = [(e["type"], e.get("error", {}).get("message", "")) for _, e in _events(r)]
            assert kinds[0][0] == "action" and kinds[-1][0] == "error" and "lost the model" in kinds[-1][1]
            assert _wait_idle(c)["requests"]["failed"] == 1


def test_a_generation_that_ignores_its_time_limit_gets_504_not_a_hang(loaded):
    def stubborn(*args, stop_event=None, **kwargs):
        time.sleep(1.5)  # ignores stop_event and time_limit
        raise RuntimeError("too late")
        yield

    config = ServiceConfig(max_concurrency=1, queue_size=1, request_timeout=0.3, stop_grace_s=0.2)
    with BackgroundServer(create_app(loaded, config, stream_plan=stubborn)) as srv:
        with httpx.Client(base_url=srv.url, timeout=30) as c:
            t0 = time.monotonic()
            r = c.post("/v1/plan", json=_plan_request())
            assert r.status_code == 504 and time.monotonic() - t0 < 1.4
            assert c.get("/health").json()["in_flight"] == 1  # the thread still runs and still holds the slot
            assert c.post("/v1/plan", json=_plan_request()).status_code in (429, 503, 504)
            _wait_idle(c, within_s=5)


def test_admission_queues_in_order_and_refuses_beyond_the_queue():
    async def scenario() -> list[str]:
        gate = Admission(max_concurrency=1, queue_size=2)
        log: list[str] = []

        async def client(name: str, timeout: float = 5) -> None:
            try:
                await gate.acquire(timeout)
            except Overloaded as exc:
                log.append(f"{name}:{exc.status}")
                return
            log.append(name)
            await asyncio.sleep(0.01)
            gate.release()

        await gate.acquire(1)  # the slot is busy
        late = asyncio.create_task(client("late", timeout=0.05))
        await asyncio.sleep(0.1)  # "late" gave up: 503
        queued = [asyncio.create_task(client(n)) for n in ("a", "b")]
        await asyncio.sleep(0.01)
        assert gate.queued == 2
        await client("c")  # queue full: 429 at once
        gate.release()
        await asyncio.gather(late, *queued)
        assert gate.running == 0 and gate.queued == 0
        return log

    assert asyncio.run(scenario()) == ["late:503", "c:429", "a", "b"]


def test_a_slot_is_free_by_the_time_its_outcome_arrives():
    async def scenario() -> list[int]:
        gate = Admission(max_concurrency=1, queue_size=0)
        worker = Worker(gate)

        def fails(emit, stop_event):
            raise RuntimeError("boom")

        held = []
        for job in [lambda emit, stop_event: "ok", fails] * 300:
            await gate.acquire(1)
            handle = worker.start(job)
            while await handle.next(1) is None:
                pass
            held.append(gate.running)  # a client reading its answer and then /health sees this
        worker.shutdown()
        return held

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads often, so a release left for after the outcome shows
    try:
        assert set(asyncio.run(scenario())) == {0}
    finally:
        sys.setswitchinterval(interval)


@pytest.mark.slow
def test_cli_serve_starts_and_answers_with_the_key_from_the_environment(model_dir):
    model = model_dir
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    command = [sys.executable, "-m", "gideon_cd.cli", "serve", "--model", str(model), "--port", str(port)]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "GIDEON_CD_API_KEY": "sk-from-env"}
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        deadline = time.monotonic() + 60
        while True:
            assert proc.poll() is None, proc.stdout.read()
            try:
                health = httpx.get(f"http://127.0.0.1:{port}/health", timeout=2).json()
                break
            except httpx.TransportError:
                assert time.monotonic() < deadline, "server did not come up"
                time.sleep(0.2)
        assert health["model"] == model.name and health["max_concurrency"] == 16 and health["auth"] == "bearer"
        url = f"http://127.0.0.1:{port}/v1/plan"
        assert httpx.post(url, json=_plan_request(max_steps=1), timeout=60).status_code == 401
        key = {"Authorization": "Bearer sk-from-env"}
        r = httpx.post(url, json=_plan_request(max_steps=1), headers=key, timeout=60)
        assert r.status_code == 200 and r.json()["steps"] >= 1
    finally:
        proc.terminate()
        proc.wait(15)


def test_cli_serve_refuses_a_missing_model(tmp_path, capsys):
    from gideon_cd.cli import main

    assert main(["serve", "--model", str(tmp_path / "nothing"), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "model directory not found" in err and err.count("\n") == 1
