"""API-key authentication of the service: a real server on loopback with a key, raw HTTP and the openai client.

Every endpoint but ``/health`` and the planning page's files needs ``Authorization: Bearer <key>``; anything
else gets 401 with an OpenAI-style error body and a ``WWW-Authenticate`` challenge.
"""

from __future__ import annotations

import httpx
import pytest

from gideon_cd.commands.serve import API_KEY_ENV, api_key_from
from gideon_cd.errors import GideonError
from gideon_cd.resources import domains_dir
from gideon_cd.service import BackgroundServer, ServiceConfig, create_app

KEY = "sk-test-0123456789"
PROBLEM = (domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl").read_text()
PLAN_REQUEST = {"domain_name": "joint_bar", "problem": PROBLEM, "max_steps": 1, "fallback": None}  # one step
CONFIG = ServiceConfig(max_concurrency=1, queue_size=4, request_timeout=30.0, api_key=KEY)


@pytest.fixture(scope="module")
def server(loaded):
    with BackgroundServer(create_app(loaded, CONFIG)) as srv:
        yield srv


@pytest.fixture()
def anonymous(server):
    with httpx.Client(base_url=server.url, timeout=60) as c:
        yield c


def _authorized(token: str = KEY) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_health_is_open_and_says_a_key_is_needed(anonymous):
    r = anonymous.get("/health")
    assert r.status_code == 200 and r.json()["auth"] == "bearer"


def test_the_planning_page_loads_without_a_key_and_its_api_calls_need_one(anonymous):
    page = anonymous.get("/")
    assert page.status_code == 200 and "<html" in page.text.lower()
    script = anonymous.get("/static/app.js")
    assert script.status_code == 200 and "Authorization" in script.text, "the page sends its Token field's key"
    assert anonymous.get("/v1/domains").status_code == 401


@pytest.mark.parametrize(
    ("headers", "invalid_token"),
    [
        ({}, False),
        ({"Authorization": "Bearer"}, False),
        ({"Authorization": f"Basic {KEY}"}, False),
        (_authorized("sk-wrong"), True),
        (_authorized(KEY[:-1]), True),
        (_authorized(KEY + "x"), True),
    ],
)
def test_requests_without_the_key_get_401_with_an_openai_error_and_a_challenge(anonymous, headers, invalid_token):
    for method, path, body in (("GET", "/v1/models", None), ("POST", "/v1/plan", PLAN_REQUEST)):
        r = anonymous.request(method, path, json=body, headers=headers)
        assert r.status_code == 401, (path, r.text)
        error = r.json()["error"]
        assert error["type"] == "Unauthorized" and error["code"] == "invalid_api_key" and error["message"]
        challenge = r.headers["www-authenticate"]
        assert challenge.startswith("Bearer ") and ('error="invalid_token"' in challenge) == invalid_token
        assert KEY not in r.text


def test_the_key_opens_every_endpoint_and_a_refused_request_leaves_the_connection_usable(anonymous):
    assert anonymous.post("/v1/plan", json=PLAN_REQUEST).status_code == 401  # its body was never read
    plan = anonymous.post("/v1/plan", json=PLAN_REQUEST, headers=_authorized())  # same keep-alive connection
    assert plan.status_code == 200, plan.text
    assert plan.json()["steps"] == 1
    models = anonymous.get("/v1/models", headers={"authorization": f"bearer {KEY}"})  # scheme is case-insensitive
    assert models.status_code == 200 and models.json()["object"] == "list"
    check = {"domain_name": "joint_bar", "problem": PROBLEM, "plan": plan.json()["plan"]}
    assert anonymous.post("/v1/validate", json=check, headers=_authorized()).status_code == 200


def test_a_server_without_a_key_needs_none(loaded):
    with BackgroundServer(create_app(loaded, ServiceConfig(queue_size=1))) as srv:
        with httpx.Client(base_url=srv.url, timeout=30) as c:
            assert c.get("/health").json()["auth"] == "none"
            assert c.get("/v1/models", headers=_authorized("anything")).status_code == 200


def test_the_openai_client_authenticates_with_its_api_key(server):
    openai = pytest.importorskip("openai")
    client = openai.OpenAI(base_url=server.url + "/v1", api_key=KEY, max_retries=0, timeout=60)
    model_ids = [m.id for m in client.models.list()]
    assert len(model_ids) == 1
    completion = client.completions.create(model=model_ids[0], prompt="(define (problem", max_tokens=3)
    assert completion.choices[0].finish_reason in {"stop", "length"}
    wrong = openai.OpenAI(base_url=server.url + "/v1", api_key="sk-wrong", max_retries=0, timeout=60)
    with pytest.raises(openai.AuthenticationError) as refused:
        wrong.models.list()
    assert refused.value.status_code == 401 and refused.value.code == "invalid_api_key"


def test_the_key_comes_from_the_flag_or_the_environment():
    assert api_key_from(None, {}) is None
    assert api_key_from(None, {API_KEY_ENV: ""}) is None  # an empty variable is unset
    assert api_key_from(None, {API_KEY_ENV: "env-key"}) == "env-key"
    assert api_key_from("flag-key", {API_KEY_ENV: "env-key"}) == "flag-key"
    with pytest.raises(GideonError, match="must not be empty"):
        api_key_from(" ", {})
