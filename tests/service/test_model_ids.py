"""Served model ids are names: ``default``, a checkpoint folder's name, a hub id; never a path on the server.

A real server on loopback over a tiny model saved in a temporary folder (an
absolute path), asked every endpoint; no answer may contain that path.
"""

from __future__ import annotations

import json
import os

import httpx
import pytest

from gideon_cd.resources import default_model_dir, domains_dir
from gideon_cd.service import BackgroundServer, ServiceConfig, create_app
from gideon_cd.service.model_ids import DEFAULT_MODEL_ID, IN_MEMORY_MODEL_ID, model_id

PROBLEM = (domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl").read_text()
SSE = {"Accept": "text/event-stream"}


def test_ids_are_names():
    bundled = default_model_dir()
    assert model_id(str(bundled)) == DEFAULT_MODEL_ID
    assert model_id(os.path.relpath(bundled)) == DEFAULT_MODEL_ID
    assert model_id(str(bundled.parent / ".." / "lm" / "default_model")) == DEFAULT_MODEL_ID
    assert model_id(str(domains_dir() / "joint_bar")) == "joint_bar"  # any existing folder: its name
    assert model_id("Qwen/Qwen2.5-0.5B-Instruct") == "Qwen/Qwen2.5-0.5B-Instruct"  # not a local path: a hub id
    assert model_id("<in-memory>") == model_id(None) == IN_MEMORY_MODEL_ID


@pytest.fixture(scope="module")
def server(loaded):
    with BackgroundServer(create_app(loaded, ServiceConfig(queue_size=4, request_timeout=30.0))) as srv:
        yield srv


def _answers(c: httpx.Client, served: str) -> list[httpx.Response]:
    """One answer from every endpoint, naming the model or not, streamed or not, and some errors."""
    plan = {"domain_name": "joint_bar", "problem": PROBLEM, "max_steps": 2}
    completion = {"prompt": "(define (problem", "max_tokens": 3}
    answers = [c.get("/health"), c.get("/v1/models"), c.get(f"/v1/models/{served}"), c.get("/v1/models/nope")]
    for body in (plan, {**plan, "model": served}, {**plan, "model": "nope"}, {**plan, "problem": "(define"}):
        answers.append(c.post("/v1/plan", json=body))
        answers.append(c.post("/v1/plan", json=body, headers=SSE))
    for body in (completion, {**completion, "model": served}, {**completion, "model": "nope"}):
        answers.append(c.post("/v1/completions", json=body))
        answers.append(c.post("/v1/completions", json={**body, "stream": True}))
    answers.append(c.post("/v1/validate", json={"domain_name": "joint_bar", "problem": PROBLEM, "plan": "(x)"}))
    return answers


def test_no_answer_names_the_server_path_of_the_model(server, model_dir):
    served = model_dir.name
    with httpx.Client(base_url=server.url, timeout=60) as c:
        answers = _answers(c, served)
    assert [m["id"] for m in answers[1].json()["data"]] == [served] and answers[2].json()["id"] == served
    assert answers[0].json()["model"] == served
    completions = [r for r in answers if r.request.url.path == "/v1/completions" and r.status_code == 200]
    assert len(completions) == 4
    for r in completions:
        lines = [line[5:].strip() for line in r.text.splitlines() if line.startswith("data:")] or [r.text]
        assert {json.loads(x)["model"] for x in lines if x != "[DONE]"} == {served}
    for path in {str(model_dir), str(model_dir.resolve())}:
        leaks = [f"{r.request.method} {r.request.url.path}" for r in answers if path in r.text]
        assert not leaks, f"{path} in the answers of {leaks}"


def test_a_request_naming_another_model_gets_404(server, model_dir):
    with httpx.Client(base_url=server.url, timeout=60) as c:
        for method, path, body in (
            ("GET", "/v1/models/other", None),
            ("POST", "/v1/plan", {"domain_name": "joint_bar", "problem": PROBLEM, "model": str(model_dir)}),
            ("POST", "/v1/completions", {"prompt": "(", "max_tokens": 1, "model": "gpt-4"}),
        ):
            r = c.request(method, path, json=body)
            assert r.status_code == 404, (path, r.text)
            error = r.json()["error"]
            assert error["code"] == "model_not_found" and model_dir.name in error["message"]
        named = c.post(
            "/v1/plan", json={"domain_name": "joint_bar", "problem": PROBLEM, "max_steps": 1, "model": model_dir.name}
        )
        assert named.status_code == 200, named.text


def test_the_openai_client_lists_and_uses_the_name(server, model_dir):
    openai = pytest.importorskip("openai")
    client = openai.OpenAI(base_url=server.url + "/v1", api_key="unused", max_retries=0, timeout=60)
    assert [m.id for m in client.models.list()] == [model_dir.name]
    assert client.models.retrieve(model_dir.name).id == model_dir.name
    completion = client.completions.create(model=model_dir.name, prompt="(define", max_tokens=2)
    assert completion.model == model_dir.name
    with pytest.raises(openai.NotFoundError):
        client.completions.create(model=str(model_dir), prompt="(define", max_tokens=2)
