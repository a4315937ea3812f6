"""A hostile client against a real ``gideon-cd serve --api-key`` on loopback (issue #36).

One server process for the module, over the bundled model (it knows eight domains, so an
unknown one is refused), with one slot and no queue, so that a single held request fills
the server. Each test asserts a bound: status codes and the one error shape
(``{"error": {"type", "message", ...}}``), no server path in any answer, a 429 for work
beyond the slots, the size of a trace, the time to an answer and to a free slot, and the
server's memory (psutil on its pid).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import psutil
import pytest

import gideon_cd
from gideon_cd.resources import default_model_dir, domains_dir

KEY = "sk-hostile-test"
AUTH = {"Authorization": f"Bearer {KEY}"}
JOINT_BAR = (domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl").read_text()
JOINT_BAR_PLAN = (domains_dir() / "joint_bar" / "examples" / "problem_00001.plan").read_text()
LAMPS = """(define (domain lamps) (:requirements :strips)
  (:predicates (off ?l) (on ?l))
  (:action switch-on :parameters (?l) :precondition (off ?l) :effect (and (on ?l) (not (off ?l))))
  (:action switch-off :parameters (?l) :precondition (on ?l) :effect (and (off ?l) (not (on ?l)))))"""
POST_ENDPOINTS = ("/v1/plan", "/v1/validate", "/v1/trace", "/v1/completions")


def lamps_problem(lamps: int, goal_on: int) -> str:
    """``lamps`` lamps, all off; the goal: the first ``goal_on`` of them on."""
    names = [f"l{i}" for i in range(lamps)]
    init = " ".join(f"(off {n})" for n in names)
    goal = " ".join(f"(on {n})" for n in names[:goal_on])
    return f"(define (problem lit) (:domain lamps) (:objects {' '.join(names)}) (:init {init}) (:goal (and {goal})))"


class Served:
    """The server process: its URL and pid."""

    def __init__(self, proc: subprocess.Popen, url: str) -> None:
        self.proc, self.url, self.pid = proc, url, proc.pid

    def health(self) -> dict:
        return httpx.get(self.url + "/health", timeout=10).json()

    def wait_idle(self, within_s: float) -> float:
        """Seconds until nothing runs or waits; fails the test after ``within_s``."""
        start = time.monotonic()
        while True:
            health = self.health()
            if health["in_flight"] == 0 and health["queued"] == 0:
                return time.monotonic() - start
            assert time.monotonic() - start < within_s, f"server still busy after {within_s} s: {health}"
            time.sleep(0.02)


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    command = [sys.executable, "-m", "gideon_cd.cli", "serve", "--port", str(port)]
    command += ["--max-concurrency", "1", "--queue-size", "0", "--request-timeout", "30"]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "GIDEON_CD_API_KEY": KEY}
    log = (tmp_path_factory.mktemp("hostile") / "serve.log").open("w")
    proc = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env)
    server = Served(proc, f"http://127.0.0.1:{port}")
    try:
        deadline = time.monotonic() + 90
        while True:
            assert proc.poll() is None, Path(log.name).read_text()
            try:
                server.health()
                break
            except httpx.TransportError:
                assert time.monotonic() < deadline, "server did not come up"
                time.sleep(0.2)
        yield server
    finally:
        proc.terminate()
        proc.wait(20)
        log.close()


@pytest.fixture()
def client(served):
    with httpx.Client(base_url=served.url, headers=AUTH, timeout=60) as c:
        yield c
    served.wait_idle(10)


def error_of(response: httpx.Response, status: int) -> dict:
    """The ``error`` object of a response in the service's one error shape, which has ``status``."""
    assert response.status_code == status, response.text[:2000]
    body = response.json()
    assert set(body) == {"error"}, body
    error = body["error"]
    assert isinstance(error["type"], str) and isinstance(error["message"], str) and error["message"]
    return error


def post_json_text(client: httpx.Client, path: str, body: dict) -> httpx.Response:
    """POST ``body`` as JSON text; a lone surrogate goes out as its ``\\ud800`` escape, as JSON allows."""
    return client.post(path, content=json.dumps(body).encode(), headers={"content-type": "application/json"})


# ---------------------------------------------------------------- text and JSON


def test_text_that_is_not_valid_unicode_gets_400_at_its_json_path(client):
    bad = "\ud800"
    plan = {"domain_name": "joint_bar", "problem": JOINT_BAR, "max_steps": 1}
    validate = {"domain_name": "joint_bar", "problem": JOINT_BAR, "plan": JOINT_BAR_PLAN}
    cases = [
        ("/v1/plan", {"domain": LAMPS + bad, "problem": lamps_problem(2, 2)}, "$.domain"),
        ("/v1/plan", {**plan, "problem": JOINT_BAR.replace("joint1", "joint1" + bad, 1)}, "$.problem"),
        ("/v1/plan", {**plan, "state": ["(in-centre joint1)", "(in-centre " + bad + ")"]}, "$.state[1]"),
        ("/v1/validate", {**validate, "plan": bad + JOINT_BAR_PLAN}, "$.plan"),
        ("/v1/trace", {**validate, "problem": bad}, "$.problem"),
        ("/v1/trace", {**validate, "domain_name": "joint" + bad}, "$.domain_name"),
        ("/v1/completions", {"prompt": "(define " + bad, "max_tokens": 2}, "$.prompt"),
        ("/v1/completions", {"prompt": ["\udfff"], "max_tokens": 2}, "$.prompt[0]"),
    ]
    for path, body, where in cases:
        error = error_of(post_json_text(client, path, body), 400)
        assert error["json_path"] == where and "not valid Unicode" in error["message"], (path, error)


def test_bad_utf8_gets_400_in_the_error_shape(client):
    latin1 = json.dumps({"domain_name": "joint_bar", "problem": JOINT_BAR + "; café"}, ensure_ascii=False)
    for path in POST_ENDPOINTS:
        for content in (b'{"problem": "\xff\xfe"}', latin1.encode("latin-1"), b"\xc3"):
            r = client.post(path, content=content, headers={"content-type": "application/json"})
            assert "not UTF-8" in error_of(r, 400)["message"], path


def test_very_deep_json_gets_400_and_the_server_keeps_serving(client):
    for content in (b"[" * 200_000 + b"]" * 200_000, b'{"state": ' + b"[" * 40 + b"]" * 40 + b"}"):
        for path in POST_ENDPOINTS:
            r = client.post(path, content=content, headers={"content-type": "application/json"})
            assert "deeper than" in error_of(r, 400)["message"], path
    ok = client.post("/v1/validate", json={"domain_name": "joint_bar", "problem": JOINT_BAR, "plan": JOINT_BAR_PLAN})
    assert ok.status_code == 200 and ok.json()["valid"]


@pytest.mark.parametrize(
    ("path", "body", "where"),
    [
        ("/v1/plan", {"max_steps": True}, "$.max_steps"),
        ("/v1/plan", {"max_steps": "5"}, "$.max_steps"),
        ("/v1/plan", {"max_steps": 2.0}, "$.max_steps"),
        ("/v1/plan", {"any_domain": 1}, "$.any_domain"),
        ("/v1/plan", {"time_limit": True}, "$.time_limit"),
        ("/v1/plan", {"shorten": "no"}, "$.shorten"),
        ("/v1/plan", {"state": "(in-centre joint1)"}, "$.state"),
        ("/v1/plan", {"problem": ["(define"]}, "$.problem"),
        ("/v1/validate", {"plan": 3}, "$.plan"),
        ("/v1/completions", {"max_tokens": True}, "$.max_tokens"),
        ("/v1/completions", {"stream": "yes"}, "$.stream"),
    ],
)
def test_json_that_is_not_what_the_schema_says_gets_400_at_its_path(client, path, body, where):
    base = {"prompt": "(define", "max_tokens": 2} if path == "/v1/completions" else {}
    if path != "/v1/completions":
        base = {"domain_name": "joint_bar", "problem": JOINT_BAR, **({"plan": ""} if path == "/v1/validate" else {})}
    error = error_of(client.post(path, json={**base, **body}), 400)
    assert error["json_path"] == where, error


def test_wrong_paths_methods_and_shapes_get_the_error_shape_too(client):
    assert error_of(client.get("/v1/nothing-here"), 404)["type"] == "NotFound"
    assert error_of(client.get("/v1/plan"), 405)["type"] == "MethodNotAllowed"
    assert error_of(client.post("/v1/plan", json=[1, 2]), 400)["json_path"] == "$"
    error = error_of(
        client.post("/v1/plan", content=b'{"problem": ', headers={"content-type": "application/json"}), 400
    )
    assert error["line"] == 1 and error["column"] == 13 and "not JSON" in error["message"]
    for constant in (b"NaN", b"-Infinity"):  # Python's json reads them; JSON has no such numbers
        r = client.post(
            "/v1/plan", content=b'{"time_limit": ' + constant + b"}", headers={"content-type": "application/json"}
        )
        assert "not JSON" in error_of(r, 400)["message"]


# ---------------------------------------------------------------- domains and paths


def test_an_unknown_domain_is_refused_naming_the_request_field_not_the_cli_flag(client):
    """The 400 tells an HTTP client what to send; that ``any_domain: true`` then plans the domain is
    tests/service/test_plan_options.py's."""
    error = error_of(client.post("/v1/plan", json={"domain": LAMPS, "problem": lamps_problem(3, 3)}), 400)
    assert error["type"] == "UnknownDomainError"
    for text in (error["message"], error["detail"]):
        assert 'set "any_domain": true in the request' in text and "--any-domain" not in text
        assert "the model default knows" in text  # by its id, not its folder


def test_no_answer_names_a_server_path(client):
    """Errors of every kind, and the answers around them: the model folder and the package never appear."""
    package = Path(gideon_cd.__file__).parent
    secrets = {str(p) for p in (default_model_dir(), default_model_dir().resolve(), package, package.resolve())}
    secrets |= {"lm/default_model", str(package.parent)}
    broken_bundled = JOINT_BAR.replace("(:init", "(:init (not-a-predicate joint1)", 1)
    other_domain = lamps_problem(2, 2)  # a problem of another domain than the bundled one named
    answers = [
        client.get("/health"),
        client.get("/v1/models"),
        client.get("/v1/models/other"),
        client.post("/v1/plan", json={"domain": LAMPS, "problem": lamps_problem(2, 2)}),  # unknown domain
        client.post(
            "/v1/plan", json={"domain": LAMPS, "problem": lamps_problem(2, 2)}, headers={"Accept": "text/event-stream"}
        ),
        client.post("/v1/plan", json={"domain_name": "joint_bar", "problem": broken_bundled}),
        client.post("/v1/plan", json={"domain_name": "joint_bar", "problem": other_domain}),
        client.post("/v1/plan", json={"domain_name": "nope", "problem": JOINT_BAR}),
        client.post("/v1/plan", json={"domain_name": "joint_bar", "problem": JOINT_BAR, "model": "gpt-4"}),
        client.post("/v1/validate", json={"domain_name": "joint_bar", "problem": JOINT_BAR, "plan": "(fly joint1)"}),
        client.post("/v1/trace", json={"domain_name": "joint_bar", "problem": JOINT_BAR, "plan": "(("}),
        client.post("/v1/completions", json={"prompt": "", "max_tokens": 1}),
        client.post("/v1/plan", content=b"\xff", headers={"content-type": "application/json"}),
        httpx.post(client.base_url.join("/v1/plan"), json={"problem": "x"}, timeout=10),  # no key: 401
    ]
    assert [r.status_code for r in answers] == [200, 200, 404, 400, 400, 400, 400, 400, 404, 200, 400, 400, 400, 401]
    for r in answers:
        for secret in secrets:
            assert secret not in r.text, f"{r.request.method} {r.request.url.path} shows {secret!r}: {r.text[:500]}"
    bundled_error = answers[5].json()["error"]
    assert bundled_error["file"] == "<problem>"


# ---------------------------------------------------------------- admission and bounded work


def _hold_the_slot(served: Served, seconds: float) -> threading.Thread:
    """A plan request that holds the server's one slot for about ``seconds``; returns once it runs."""
    body = {
        "domain_name": "joint_bar",
        "problem": JOINT_BAR,
        "max_steps": 1000,
        "stop_at_goal": False,
        "avoid_loops": False,
        "time_limit": seconds,
    }
    holder = threading.Thread(target=lambda: httpx.post(served.url + "/v1/plan", json=body, headers=AUTH, timeout=60))
    holder.start()
    deadline = time.monotonic() + 10
    while served.health()["in_flight"] == 0:
        assert time.monotonic() < deadline, "the holding request never started"
        time.sleep(0.01)
    return holder


def test_trace_and_validate_get_429_when_the_slots_are_full(served, client):
    task = {"domain_name": "joint_bar", "problem": JOINT_BAR, "plan": JOINT_BAR_PLAN}
    plan = {"domain_name": "joint_bar", "problem": JOINT_BAR, "max_steps": 1}
    holder = _hold_the_slot(served, 3.0)
    try:
        for path, body in (("/v1/trace", task), ("/v1/validate", task), ("/v1/plan", plan)):
            r = client.post(path, json=body)
            assert error_of(r, 429)["type"] == "Overloaded" and r.headers["retry-after"], path
    finally:
        holder.join(30)
    served.wait_idle(5)
    assert client.post("/v1/trace", json=task).status_code == 200
    assert served.health()["requests"]["rejected"] >= 3


def test_a_trace_that_would_be_huge_is_refused_naming_its_limit(served, client):
    lamps = 3000
    steps = [f"(switch-{way} l{i % lamps})" for i in range(2000) for way in ("on", "off")]  # 4,000 executable steps
    body = {"domain": LAMPS, "problem": lamps_problem(lamps, 1), "plan": "\n".join(steps)}
    start = time.monotonic()
    r = client.post("/v1/trace", json=body)
    took = time.monotonic() - start
    assert r.status_code == 413 or len(r.content) < 50e6
    error = error_of(r, 413)
    assert (
        "MAX_TRACE_BYTES" in error["message"] and "/v1/validate" in error["message"] and error["json_path"] == "$.plan"
    )
    assert took < 20
    assert served.wait_idle(2) < 2
    report = client.post("/v1/validate", json=body)
    assert report.status_code == 200 and report.json()["executable_steps"] == 4000 and len(report.content) < 100_000


@pytest.mark.slow
def test_a_1000_block_problem_is_answered_in_time_frees_its_slot_and_its_memory(served, client):
    import random

    def blocksworld(n: int, towers: int) -> str:
        """``n`` blocks in ``towers`` random towers (``n`` towers: all on the table); the goal, one random tower."""
        rng = random.Random(n + towers)
        blocks = [f"b{i}" for i in range(n)]
        order = rng.sample(blocks, n)
        init = ["(handempty)"]
        for t in range(towers):
            stack = order[t::towers]
            init += [f"(ontable {stack[0]})", f"(clear {stack[-1]})"]
            init += [f"(on {a} {b})" for b, a in zip(stack, stack[1:], strict=False)]
        goal_tower = rng.sample(blocks, n)
        goal = " ".join(f"(on {a} {b})" for a, b in zip(goal_tower, goal_tower[1:], strict=False))
        head = f"(define (problem bw{n}) (:domain blocksworld) (:objects {' '.join(blocks)})"
        return f"{head} (:init {' '.join(init)}) (:goal (and {goal})))"

    server = psutil.Process(served.pid)
    before = server.memory_info().rss
    # 1,000 blocks twice (the issue's case; the grounding limit refuses it), in towers and on the table, and 700
    # blocks (under the limit: the time limit ends it)
    for n, towers in ((1000, 40), (1000, 1000), (700, 700)):
        start = time.monotonic()
        problem = blocksworld(n, towers)
        r = client.post("/v1/plan", json={"domain_name": "blocksworld", "problem": problem, "time_limit": 5})
        assert time.monotonic() - start < 10, (n, r.text[:300])
        if r.status_code == 200:
            assert r.json()["status"] in {"timeout", "solved"}
        else:
            assert error_of(r, 400)["type"] == "LimitError"
        assert served.wait_idle(2) < 2
    grown = server.memory_info().rss - before
    assert grown < 1 << 30, f"server RSS grew {grown / 2**20:.0f} MiB"
