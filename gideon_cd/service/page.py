"""The planning page: plain HTML/JS/CSS served at ``/``, and the two endpoints it needs besides the API's.

``GET /`` is the page (files in ``gideon_cd/service/static``, no build step);
``GET /v1/domains`` lists the bundled domains with their example problems (PDDL
text, to fill the page's editors); ``POST /v1/trace`` replays a plan and returns
the fluent state after every executable step and which goal conjuncts hold in it,
so the page can show each step's state and tick the goals off as a plan streams
in (the plan stream itself stays as it is: the page traces the plan so far).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from starlette.concurrency import run_in_threadpool

from gideon_cd.pddl.logic import conjuncts, format_atom, format_formula
from gideon_cd.pddl.plan_text import PlanStep, parse_plan
from gideon_cd.pddl.simulator import Simulator, State
from gideon_cd.pddl.state import state_from_atoms
from gideon_cd.pddl.task import Task
from gideon_cd.pddl.validate import replay
from gideon_cd.resources import bundled_domains, domain_path
from gideon_cd.service.schemas import ValidateRequest
from gideon_cd.service.tasks import load_request_task

STATIC = Path(__file__).resolve().parent / "static"


def add_page_routes(app: FastAPI) -> None:
    """Serve the page at ``/`` (its files under ``/static``), ``GET /v1/domains`` and ``POST /v1/trace``."""
    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.get("/", include_in_schema=False)
    async def page() -> FileResponse:
        return FileResponse(STATIC / "index.html", media_type="text/html")

    @app.get("/v1/domains")
    async def domains() -> dict[str, Any]:
        return await run_in_threadpool(bundled_examples)

    @app.post("/v1/trace")
    async def trace_plan(body: ValidateRequest) -> dict[str, Any]:
        """The states a plan passes through (same body as ``/v1/validate``)."""
        return await run_in_threadpool(_trace, body)


def bundled_examples() -> dict[str, Any]:
    """Every bundled domain's PDDL text and its example problems' texts, by name."""
    listed = []
    for name in bundled_domains():
        path = domain_path(name)
        examples = [{"name": p.stem, "problem": p.read_text()} for p in sorted(path.parent.glob("examples/*.pddl"))]
        listed.append({"name": name, "domain": path.read_text(), "examples": examples})
    return {"object": "list", "data": listed}


def trace(task: Task, steps: list[PlanStep], state: State | None = None) -> dict[str, Any]:
    """The plan's replay report, its goal conjuncts, and the fluent state and goal truths before and after each step.

    States list only fluent facts (static ones never change and would drown the rest); a
    step's ``added``/``deleted`` are its changes. The trace stops at the first step that
    cannot run, which the report describes.
    """
    sim = Simulator(task)
    start = sim.initial_state if state is None else state
    report = replay(sim, steps, start)
    goals = conjuncts(task.goal)
    states = [start]
    for step in steps[: report.executable_steps]:
        states.append(sim.apply(states[-1], step.action, check=False))

    def snapshot(now: State, before: State | None) -> dict[str, Any]:
        fluent = {atom for atom in now if atom[0] not in task.static_predicates}
        previous = fluent if before is None else {a for a in before if a[0] not in task.static_predicates}
        return {
            "state": [format_atom(a) for a in sorted(fluent)],
            "added": [format_atom(a) for a in sorted(fluent - previous)],
            "deleted": [format_atom(a) for a in sorted(previous - fluent)],
            "goals": [sim.holds(goal, now, {}) for goal in goals],
        }

    return {
        "goals": [format_formula(goal) for goal in goals],
        "initial": snapshot(start, None),
        "steps": [
            {"index": i, "action": str(step.action), **snapshot(states[i + 1], states[i])}
            for i, step in enumerate(steps[: report.executable_steps])
        ],
        "summary": report.summary(),
        "report": report.to_dict(),
    }


def _trace(body: ValidateRequest) -> dict[str, Any]:
    task = load_request_task(body.domain, body.domain_name, body.problem)
    state = state_from_atoms(task, body.state, where="$.state") if body.state is not None else None
    return trace(task, list(parse_plan(body.plan).steps), state)
