"""The planning page, in a real headless Chromium against the real server on loopback, with the bundled model.

The page's own endpoints (``/v1/domains``, ``/v1/trace``) are checked with httpx first;
the browser tests need Debian's ``chromium`` and ``chromium-driver`` (``.ci/run`` installs
them) and skip, saying so, only where ``/usr/bin/chromium`` is absent.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import httpx
import pytest

from gideon_cd.resources import bundled_domains, domain_path
from gideon_cd.service import BackgroundServer, create_app

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
# What headless Chromium needs on these machines (no sandbox as root; no calls to Google's hosts).
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=1400,1000",
)
JOINT_BAR = domain_path("joint_bar").parent / "examples"
PROBLEM = (JOINT_BAR / "problem_00001.pddl").read_text()
REFERENCE_PLAN = (JOINT_BAR / "problem_00001.plan").read_text()


@pytest.fixture(scope="module")
def server(one_torch_thread):
    from gideon_cd.lm.loading import load_model

    with BackgroundServer(create_app(load_model(None))) as srv:
        yield srv


@pytest.fixture(scope="module")
def bare_server():
    """A server with no model: enough for the endpoints that plan nothing (the page's files, domains, traces)."""
    with BackgroundServer(create_app(None)) as srv:
        yield srv


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is absent: the page's browser tests need Debian's chromium and chromium-driver")
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    options = Options()
    options.binary_location = str(CHROMIUM)
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}")
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    try:
        yield driver
    finally:
        driver.quit()


@pytest.fixture()
def page(browser, server):
    """The page, freshly loaded and ready (its domains and models fetched)."""
    browser.get(server.url + "/")
    wait_for(lambda: browser.execute_script("return document.body.dataset.ready") == "true", what="the page's data")
    return browser


def wait_for(condition: Callable[[], object], within_s: float = 120.0, what: str = "the page") -> object:
    deadline = time.monotonic() + within_s
    while not (value := condition()):
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)
    return value


def texts(driver, css: str) -> list[str]:
    return [e.text for e in driver.find_elements("css selector", css)]


def classes(driver, css: str) -> list[str]:
    return [e.get_attribute("class") for e in driver.find_elements("css selector", css)]


def plan_and_watch(driver, click: Callable[[], None]) -> list[int]:
    """Click, then poll the plan until it is done; the step counts seen on the way (to tell streaming apart)."""
    click()
    seen = [len(driver.find_elements("css selector", "#steps li"))]
    deadline = time.monotonic() + 180
    while driver.execute_script("return document.body.dataset.done") != "true":
        assert driver.find_element("id", "error").get_attribute("hidden"), driver.find_element("id", "error").text
        assert time.monotonic() < deadline, "the plan did not finish"
        seen.append(len(driver.find_elements("css selector", "#steps li")))
        time.sleep(0.02)
    return seen


# ---------------------------------------------------------------- the page's endpoints


def test_the_page_and_its_files_are_served(bare_server):
    page = httpx.get(bare_server.url + "/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert "/static/app.js" in page.text
    for name, kind in (("app.js", "javascript"), ("style.css", "text/css")):
        served = httpx.get(f"{bare_server.url}/static/{name}")
        assert served.status_code == 200 and kind in served.headers["content-type"]
    assert httpx.get(bare_server.url + "/static/../app.py").status_code == 404


def test_domains_lists_every_bundled_domain_with_its_examples(bare_server):
    listed = httpx.get(bare_server.url + "/v1/domains").json()["data"]
    assert [d["name"] for d in listed] == bundled_domains()
    joint_bar = next(d for d in listed if d["name"] == "joint_bar")
    assert joint_bar["domain"] == domain_path("joint_bar").read_text()
    assert joint_bar["examples"][0] == {"name": "problem_00001", "problem": PROBLEM}


def test_trace_gives_each_steps_fluent_state_and_goal_truths(bare_server):
    body = {"domain_name": "joint_bar", "problem": PROBLEM, "plan": REFERENCE_PLAN}
    trace = httpx.post(bare_server.url + "/v1/trace", json=body).json()
    steps = trace["steps"]
    assert len(steps) == trace["report"]["plan_length"] and trace["summary"].startswith("valid plan")
    assert trace["goals"] and not any(trace["initial"]["goals"]) and all(steps[-1]["goals"])
    first = steps[0]
    assert first["added"] and set(first["added"]) <= set(first["state"])
    assert not set(first["deleted"]) & set(first["state"])
    assert not any(fact.startswith("(connected") for fact in first["state"])  # static facts are left out
    # from a given state, and stopping at the first step that cannot run
    inapplicable = "(release-links link1 link2 joint1 gleft gright)\n"
    broken = httpx.post(bare_server.url + "/v1/trace", json={**body, "plan": inapplicable}).json()
    assert broken["steps"] == [] and broken["report"]["failure"]["step"] == 1


# ---------------------------------------------------------------- in the browser


@pytest.mark.slow
def test_the_page_loads_the_bundled_domains_and_the_model(page):
    assert texts(page, "#domain-select option")[1:] == bundled_domains()
    assert "(define (domain" in page.find_element("id", "domain-text").get_attribute("value")  # the first known one
    assert "(define (problem" in page.find_element("id", "problem-text").get_attribute("value")
    assert texts(page, "#mode option") == ["free", "grammar", "state", "search"]
    assert page.find_element("id", "model").get_attribute("value")
    assert "model:" in page.find_element("id", "server-info").text


def choose_joint_bar(driver) -> None:
    from selenium.webdriver.support.select import Select

    Select(driver.find_element("id", "domain-select")).select_by_visible_text("joint_bar")
    Select(driver.find_element("id", "example-select")).select_by_visible_text("problem_00001")
    Select(driver.find_element("id", "mode")).select_by_visible_text("state")


@pytest.mark.slow
def test_a_plan_streams_in_and_the_goal_list_completes_then_a_replan_keeps_the_prefix(page):
    choose_joint_bar(page)
    assert page.find_element("id", "problem-text").get_attribute("value") == PROBLEM
    seen = plan_and_watch(page, page.find_element("id", "plan-button").click)
    steps = texts(page, "#steps li code")
    assert steps and any(0 < n < len(steps) for n in seen), f"no partial plan was ever shown: {sorted(set(seen))}"
    wait_for(lambda: all(c == "met" for c in classes(page, "#goals li")), within_s=10, what="every goal ticked")
    assert len(classes(page, "#goals li")) == 3  # the problem's three goal conjuncts
    result = page.find_element("id", "result")
    assert result.get_attribute("class") == "valid" and f"valid plan of {len(steps)} steps" in result.text
    assert all("traced" in c.split() for c in classes(page, "#steps li"))
    # replan from step 3: steps 0..3 stay, the rest is planned again from the state after step 3
    plan_and_watch(page, page.find_elements("css selector", "#steps li .replan")[3].click)
    again = texts(page, "#steps li code")
    assert again[:4] == steps[:4] and page.find_element("id", "result").get_attribute("class") == "valid"
    assert all(c == "met" for c in classes(page, "#goals li"))


@pytest.mark.slow
def test_a_bad_problem_shows_its_located_error(page):
    choose_joint_bar(page)
    lines = PROBLEM.split("\n")
    at = next(i for i, line in enumerate(lines) if "(:init" in line) + 1
    lines.insert(at, "    (in-centre joint9)")
    page.execute_script("document.getElementById('problem-text').value = arguments[0]", "\n".join(lines))
    page.find_element("id", "plan-button").click()
    error = page.find_element("id", "error")
    wait_for(lambda: not error.get_attribute("hidden"), within_s=30, what="the error")
    assert error.text == f"<problem>:{at + 1}:16: undeclared object 'joint9'"
    problem = page.find_element("id", "problem-text")
    assert "bad" in problem.get_attribute("class")
    selection = "const a = arguments[0]; return a.value.slice(a.selectionStart, a.selectionEnd)"
    selected = page.execute_script(selection, problem)
    assert selected == "joint9)"  # the editor selects the place the error names
    assert texts(page, "#steps li") == []
