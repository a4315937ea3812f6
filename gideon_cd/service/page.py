"""The planning page: plain HTML/JS/CSS served at ``/``, and the two endpoints it needs besides the API's.

``GET /`` is the page (files in ``gideon_cd/service/static``, no build step);
``GET /v1/domains`` lists the bundled domains with their example problems (PDDL
text, to fill the page's editors); ``POST /v1/trace`` replays a plan and returns
the fluent state after every executable step and which goal conjuncts hold in it,
so the page can show each step's state and tick the goals off as a plan streams
in (the plan stream itself stays as it is: the page traces the plan so far).

A trace grows as steps x fluent facts (4,000 steps over 3,000 objects would be
hundreds of megabytes), so it is bounded: it runs under admission control like
planning (429 when the server is full) and lists at most :data:`MAX_TRACE_BYTES`
of atom text; a longer one is refused with 413 naming that limit, before more is
built. ``/v1/validate`` checks a plan of any length with an answer that does not
grow with the states.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.concurrency import run_in_threadpool

from gideon_cd.errors import GideonError
from gideon_cd.pddl.logic import conjuncts, format_atom, format_formula
from gideon_cd.pddl.plan_text import PlanStep, parse_plan
from gideon_cd.pddl.simulator import Simulator, State
from gideon_cd.pddl.state import state_from_atoms
from gideon_cd.pddl.task import Task
from gideon_cd.pddl.validate import replay
from gideon_cd.resources import bundled_domains, domain_path
from gideon_cd.service.schemas import ValidateRequest
from gideon_cd.service.tasks import client_error_body, load_request_task

STATIC = Path(__file__).resolve().parent / "static"
MAX_TRACE_BYTES = 16 << 20  # atom text a trace may list (about its answer's size); a longer one gets 413


class TraceTooLarge(GideonError):
    """A trace would list more atom text than its limit allows (413)."""


class TraceStopped(GideonError):
    """The client left, or the request's time ran out, while its trace was built."""


def add_page_routes(app: FastAPI) -> None:
    """Serve the page at ``/`` (its files under ``/static``), ``GET /v1/domains`` and ``POST /v1/trace``."""
    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.get("/", include_in_schema=False)
    async def page() -> FileResponse:
        return FileResponse(STATIC / "index.html", media_type="text/html")

    @app.get("/v1/domains")
    async def domains() -> dict[str, Any]:
        return await run_in_threadpool(bundled_examples)

    @app.post("/v1/trace", response_model=None)
    async def trace_plan(request: Request, body: ValidateRequest) -> Response:
        """The states a plan passes through (same body as ``/v1/validate``).

        It holds a slot while it runs (429 when the server is full), and a trace that
        would list more than :data:`MAX_TRACE_BYTES` of atoms gets 413, naming the limit.
        """
        try:
            content = await request.app.state.service.call(request, lambda stop_event: _trace_json(body, stop_event))
        except TraceTooLarge as exc:
            return JSONResponse(client_error_body(exc), status_code=413)
        return Response(content, media_type="application/json")


def bundled_examples() -> dict[str, Any]:
    """Every bundled domain's PDDL text and its example problems' texts, by name."""
    listed = []
    for name in bundled_domains():
        path = domain_path(name)
        examples = [{"name": p.stem, "problem": p.read_text()} for p in sorted(path.parent.glob("examples/*.pddl"))]
        listed.append({"name": name, "domain": path.read_text(), "examples": examples})
    return {"object": "list", "data": listed}


def trace(
    task: Task,
    steps: list[PlanStep],
    state: State | None = None,
    *,
    max_bytes: int | None = MAX_TRACE_BYTES,
    stop_event: threading.Event | None = None,
) -> dict[str, Any]:
    """The plan's replay report, its goal conjuncts, and the fluent state and goal truths before and after each step.

    States list only fluent facts (static ones never change and would drown the rest); a
    step's ``added``/``deleted`` are its changes. The trace stops at the first step that
    cannot run, which the report describes. Raises :class:`TraceTooLarge` as soon as its
    JSON passes ``max_bytes`` (``None``: no limit), and :class:`TraceStopped` once
    ``stop_event`` is set.
    """
    sim = Simulator(task)
    start = sim.initial_state if state is None else state
    report = replay(sim, steps, start)
    runnable = steps[: report.executable_steps]
    snapshots = _Snapshots(task, sim, max_bytes)
    now, facts = start, snapshots.fluent(start)
    initial = snapshots.take(now, facts, facts)
    traced = []
    for i, step in enumerate(runnable):
        snapshots.check(i, len(runnable), stop_event)
        after = sim.apply(now, step.action, check=False)
        after_facts = snapshots.fluent(after)
        traced.append({"index": i, "action": str(step.action), **snapshots.take(after, after_facts, facts)})
        now, facts = after, after_facts
    snapshots.check(len(runnable), len(runnable), stop_event)
    return {
        "goals": [format_formula(goal) for goal in snapshots.goals],
        "initial": initial,
        "steps": traced,
        "summary": report.summary(),
        "report": report.to_dict(),
    }


class _Snapshots:
    """A trace's states as it lists them (each atom formatted once), and the bytes of JSON they take so far."""

    def __init__(self, task: Task, sim: Simulator, max_bytes: int | None) -> None:
        self.task, self.sim, self.max_bytes = task, sim, max_bytes
        self.goals = conjuncts(task.goal)
        self.listed = 0  # atoms with their quotes and commas, goal truths, keys
        self._texts: dict[Any, str] = {}

    def fluent(self, state: State) -> set:
        return {atom for atom in state if atom[0] not in self.task.static_predicates}

    def take(self, now: State, facts: set, previous: set) -> dict[str, Any]:
        """The snapshot of ``now`` (fluent ``facts``), with its changes from ``previous``."""
        self.listed += 64 + 6 * len(self.goals)  # its keys, and a true or false for each goal
        return {
            "state": self._names(facts),
            "added": self._names(facts - previous),
            "deleted": self._names(previous - facts),
            "goals": [self.sim.holds(goal, now, {}) for goal in self.goals],
        }

    def check(self, done: int, total: int, stop_event: threading.Event | None) -> None:
        """Raise once the trace is past its limit or stopped, ``done`` of its ``total`` steps traced."""
        if self.max_bytes is not None and self.listed > self.max_bytes:
            raise TraceTooLarge(
                f"the trace passes {self.max_bytes:,} bytes (the server's limit, MAX_TRACE_BYTES) at step {done} "
                f"of {total}: a trace grows as steps x fluent facts; trace a prefix of the plan, or check the "
                "whole plan with /v1/validate, whose answer does not grow with the states",
                json_path="$.plan",
            )
        if stop_event is not None and stop_event.is_set():
            raise TraceStopped("the trace stopped: the client left or the request's time ran out")

    def _names(self, atoms: set) -> list[str]:
        out = []
        for atom in sorted(atoms):
            text = self._texts.get(atom)
            if text is None:
                text = self._texts[atom] = format_atom(atom)
            out.append(text)
            self.listed += len(text) + 4
        return out


def _trace_json(body: ValidateRequest, stop_event: threading.Event) -> bytes:
    """The request's trace as JSON, encoded here (a worker thread), not on the event loop."""
    task = load_request_task(body.domain, body.domain_name, body.problem)
    state = state_from_atoms(task, body.state, where="$.state") if body.state is not None else None
    return json.dumps(trace(task, list(parse_plan(body.plan).steps), state, stop_event=stop_event)).encode()
