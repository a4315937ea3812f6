"""The planning service: a FastAPI app over one loaded model.

Endpoints: ``POST /v1/plan`` (JSON, or Server-Sent Events with one event per
action), ``POST /v1/validate``, ``GET /health``, ``GET /v1/models`` and an
OpenAI-compatible ``POST /v1/completions``. Requests run in worker threads
behind :class:`~gideon_cd.service.concurrency.Admission`; the event loop only
moves events, watches for disconnects and enforces time limits, so a slow or
stuck generation never blocks ``/health`` or the 429s. Plan requests to a
``step``-format model (the bundled one) share generations through the
:class:`~gideon_cd.service.batching.Batcher`; other model work (search mode,
whole-plan models, completions) runs one request at a time.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import threading
import time
import uuid
from collections.abc import AsyncIterator, Callable, Iterator
from contextlib import asynccontextmanager, contextmanager
from dataclasses import dataclass, field
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response, StreamingResponse
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

from gideon_cd.decoding.modes import Mode
from gideon_cd.errors import GideonError, InternalError
from gideon_cd.lm.options import DEFAULT_TIME_LIMIT
from gideon_cd.lm.prompts import STEPWISE_FORMATS
from gideon_cd.lm.results import PlanResult
from gideon_cd.pddl.budget import DEFAULT_MAX_GROUNDING
from gideon_cd.pddl.plan_text import parse_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.state import state_from_atoms
from gideon_cd.pddl.validate import replay
from gideon_cd.service.batching import Batcher
from gideon_cd.service.completions import complete
from gideon_cd.service.concurrency import Admission, Job, Overloaded, Worker
from gideon_cd.service.limits import ApiKeyAuth, BodySizeLimit, InternalErrorGuard, JsonBodyCheck, internal_message
from gideon_cd.service.model_ids import UnknownModel, check_requested_model, model_id, named_by_id
from gideon_cd.service.page import add_page_routes
from gideon_cd.service.schemas import (
    CompletionRequest,
    PlanRequest,
    ValidateRequest,
    error_body,
    json_path,
)
from gideon_cd.service.tasks import client_error_body, load_request_task

log = logging.getLogger("gideon_cd.service")

StreamPlan = Callable[..., Iterator[Any]]


@dataclass(frozen=True)
class ServiceConfig:
    """Limits of one server; every one is a ``gideon-cd serve`` flag."""

    max_concurrency: int = 16  # requests in progress at once (batched plans share generations; other work takes turns)
    queue_size: int = 16  # requests waiting for a slot; more get 429
    request_timeout: float = 120.0  # seconds per request, waiting included; the cap on a request's time_limit
    max_body_bytes: int = 1 << 20  # larger request bodies get 413
    max_steps_limit: int = 1000  # the largest max_steps a plan request may ask for
    max_grounding_limit: int = DEFAULT_MAX_GROUNDING  # the largest max_grounding a plan request may ask for
    max_tokens_limit: int = 4096  # the largest max_tokens a completion request may ask for
    stop_grace_s: float = 5.0  # after the deadline, how long a generation may take to notice its stop signal
    poll_interval_s: float = 0.1  # how often a waiting request checks for a client disconnect
    keepalive_s: float = 15.0  # an SSE comment line this often while nothing else is sent
    batch_size: int = 16  # plan rows decoded together in one round; 1 turns batching off
    batch_wait_s: float = 0.01  # an idle batcher waits this long for more requests before its first round
    api_key: str | None = field(default=None, repr=False)  # when set, every endpoint but /health needs it (401)


class ClientGone(Exception):
    """The client disconnected before its generation started."""


class GenerationStuck(Exception):
    """A generation ignored its stop signal past the grace period; the request gets 504."""


class Service:
    """What the endpoints share: the model, the limits, the admission gate and the worker threads."""

    def __init__(self, model: Any, config: ServiceConfig, stream_plan: StreamPlan | None) -> None:
        self.model_id = model_id(getattr(model, "name", None))  # what clients see: a name, never a path
        self.model = named_by_id(model, self.model_id)  # so messages built from the model's name show no path
        self.config = config
        self.admission = Admission(config.max_concurrency, config.queue_size)
        self.worker = Worker(self.admission)
        self.batcher = Batcher(config.batch_size, config.batch_wait_s)
        self._solo = threading.Lock()  # model work outside the batcher: one request at a time
        self._stream_plan = stream_plan
        self._own_planner = stream_plan is not None  # a replaced planner (tests) plans every request itself
        self.started = time.time()
        self.counts = {"accepted": 0, "rejected": 0, "cancelled": 0, "failed": 0}
        self.jobs: set[Job] = set()

    def batches(self, mode: Mode) -> bool:
        """Whether a plan request in ``mode`` joins the batcher (the real planner, a stepwise model, not search)."""
        stepwise = getattr(self.model, "prompt_format", None) in STEPWISE_FORMATS
        return not self._own_planner and self.config.batch_size > 1 and stepwise and mode != Mode.SEARCH

    def plan_in_batch(self, request: PlanRequest, task: Any, initial: Any, deadline: float, emit, stop_event) -> Any:
        """Prepare the request's plan here (its own thread), then plan it as a row of the batch."""
        from gideon_cd.lm.loading import load_model
        from gideon_cd.lm.planning import prepare_plan

        options = request.plan_options(time_limit=max(0.001, deadline - time.monotonic()))
        options.check(request.mode)
        prepared = prepare_plan(task, None, load_model(self.model), request.mode, options, initial, stop_event)
        walked = self.batcher.plan(prepared, emit, stop_event)
        result = None
        for item in prepared.completed(walked):  # a fallback search runs here, in the request's thread
            if isinstance(item, PlanResult):
                result = item
            else:
                emit(item)
        return result

    @contextmanager
    def solo(self, stop_event: threading.Event) -> Iterator[None]:
        """Hold the turn for model work outside the batcher; give up waiting once ``stop_event`` is set."""
        while not self._solo.acquire(timeout=self.config.poll_interval_s):
            if stop_event.is_set():
                raise ClientGone()
        try:
            yield
        finally:
            self._solo.release()

    def stream_plan(self, *args: Any, **kwargs: Any) -> Iterator[Any]:
        if self._stream_plan is None:
            from gideon_cd.lm.planning import stream_plan

            self._stream_plan = stream_plan
        return self._stream_plan(*args, **kwargs)

    async def start(self, request: Request, work: Callable[[Callable[[Any], None], Any], Any], wait_s: float) -> Job:
        """Wait for a slot (at most ``wait_s``), then run ``work(emit, stop_event)`` in a worker thread.

        A client that left while its request waited in the queue gets no generation.
        """
        try:
            await self.admission.acquire(wait_s)
        except Overloaded:
            self.counts["rejected"] += 1
            raise
        except asyncio.CancelledError:  # the client left while queued (Starlette cancels the handler)
            self.counts["cancelled"] += 1
            raise
        if await request.is_disconnected():
            self.admission.release()
            self.counts["cancelled"] += 1
            raise ClientGone()
        self.counts["accepted"] += 1
        job = self.worker.start(work)
        self.jobs.add(job)
        return job

    async def call(self, request: Request, work: Callable[[threading.Event], Any]) -> Any:
        """``work(stop_event)``'s value, run in a worker thread under admission control (429 when full).

        For the endpoints that need no model (validate, trace): they hold a slot as
        planning does, so a flood of them is refused, not queued without end.
        ``stop_event`` is set when the client leaves or the request's time is up.
        """
        timeout = self.config.request_timeout
        job = await self.start(request, lambda _emit, stop_event: work(stop_event), wait_s=timeout)
        value = await _last(self.outcomes(request, job, time.monotonic() + timeout))
        if value is None:
            raise ClientGone()
        return value

    async def outcomes(self, request: Request, job: Job, deadline: float) -> AsyncIterator[tuple[str, Any]]:
        """``("item", x)`` for each thing the job emits, ``("tick", None)`` while waiting, then ``("done", value)``.

        Stops the job when the client disconnects (and ends without "done"), or
        when it runs past ``deadline`` (its own time limit should have stopped it).
        Re-raises the job's exception.
        """
        try:
            while True:
                got = await job.next(self.config.poll_interval_s)
                if got is None:
                    if await request.is_disconnected():
                        return
                    late = time.monotonic() - deadline
                    if late > self.config.stop_grace_s:
                        job.stop_event.set()
                    if late > 2 * self.config.stop_grace_s:
                        raise GenerationStuck("generation did not stop at its time limit")
                    yield ("tick", None)
                    continue
                kind, value = got
                if kind == "error":
                    self.counts["failed"] += 1
                    raise value
                yield got
                if kind == "done":
                    return
        finally:
            if not job.done.is_set():  # the client left, or the request failed, before the job ended
                self.counts["cancelled"] += 1
            job.stop_event.set()  # no effect on a finished job; stops an abandoned one
            self.jobs.discard(job)

    def health(self) -> dict[str, Any]:
        c = self.config
        return {
            "status": "ok",
            "model": self.model_id,
            "pid": os.getpid(),  # which process answered: a server run with --workers has several
            "in_flight": self.admission.running,
            "queued": self.admission.queued,
            "max_concurrency": c.max_concurrency,
            "queue_size": c.queue_size,
            "request_timeout_s": c.request_timeout,
            "default_time_limit_s": min(DEFAULT_TIME_LIMIT, c.request_timeout),  # a plan request without time_limit
            "max_body_bytes": c.max_body_bytes,
            "auth": "bearer" if c.api_key else "none",
            "batching": self.batcher.stats(),
            "uptime_s": round(time.time() - self.started, 3),
            "requests": dict(self.counts),
        }

    def shutdown(self) -> None:
        for job in list(self.jobs):
            job.stop_event.set()
        self.batcher.close()
        self.worker.shutdown()


def create_app(model: Any, config: ServiceConfig | None = None, *, stream_plan: StreamPlan | None = None) -> FastAPI:
    """The service app over ``model`` (a loaded model, see :func:`gideon_cd.lm.loading.load_model`).

    ``stream_plan`` replaces :func:`gideon_cd.lm.planning.stream_plan` (same
    signature); the default is the real planner.
    """
    service = Service(model, config or ServiceConfig(), stream_plan)

    @asynccontextmanager
    async def lifespan(_app: FastAPI):
        yield
        service.shutdown()

    app = FastAPI(title="gideon-cd planning service", version="1", lifespan=lifespan)
    app.state.service = service
    app.add_middleware(JsonBodyCheck)  # inside the size limit: reads a bounded body
    app.add_middleware(BodySizeLimit, max_bytes=service.config.max_body_bytes)
    if service.config.api_key:  # outside the size limit: no body is read for a request without the key
        app.add_middleware(ApiKeyAuth, api_key=service.config.api_key)
    app.add_middleware(InternalErrorGuard)  # added last: outermost of ours
    _add_error_handlers(app)
    _add_info_routes(app, service)
    _add_completion_route(app, service)
    add_page_routes(app)  # the planning page at / (gideon_cd/service/page.py)

    @app.post("/v1/validate")
    async def validate_plan(request: Request, body: ValidateRequest) -> dict[str, Any]:
        """The plan's replay report; it holds a slot while it runs (429 when the server is full)."""
        return await service.call(request, lambda _stop_event: _validate(body))

    @app.post("/v1/plan")
    async def plan(request: Request, body: PlanRequest) -> Response:
        cfg = service.config
        check_requested_model(body.model, service.model_id)
        if body.max_steps > cfg.max_steps_limit:
            raise GideonError(f"max_steps is limited to {cfg.max_steps_limit}", json_path="$.max_steps")
        if body.max_grounding > cfg.max_grounding_limit:
            raise GideonError(f"max_grounding is limited to {cfg.max_grounding_limit}", json_path="$.max_grounding")
        task = await run_in_threadpool(load_request_task, body.domain, body.domain_name, body.problem)
        initial = state_from_atoms(task, body.state, where="$.state") if body.state is not None else None
        time_limit = min(body.time_limit or cfg.request_timeout, cfg.request_timeout)
        deadline = time.monotonic() + time_limit
        whole = not _wants_events(request)  # a JSON answer is a whole plan (plan()); a stream's result, the steps sent
        unset = [name for name in ("shorten", "restart_search") if getattr(body, name) is None]
        body = body.model_copy(update=dict.fromkeys(unset, whole))

        batched = service.batches(body.mode)

        def work(emit: Callable[[Any], None], stop_event: Any) -> Any:
            if batched:
                return service.plan_in_batch(body, task, initial, deadline, emit, stop_event)
            with service.solo(stop_event):
                return _plan_alone(service, body, task, initial, deadline, emit, stop_event)

        job = await service.start(request, work, wait_s=time_limit)
        return await _plan_response(service, request, job, deadline)

    return app


def _plan_alone(service: Service, body: PlanRequest, task: Any, initial: Any, deadline: float, emit, stop_event) -> Any:
    """The request's plan by the planner alone (``stream_plan``), its steps handed to ``emit``; the result."""
    result = None
    for item in service.stream_plan(
        task,
        None,
        model=service.model,
        mode=body.mode,
        options=body.plan_options(time_limit=max(0.001, deadline - time.monotonic())),
        initial_state=initial,
        stop_event=stop_event,
    ):
        if isinstance(item, PlanResult):
            result = item
        else:
            emit(item)
    if result is None:
        raise RuntimeError("the planner ended without a result")
    return result


def _add_info_routes(app: FastAPI, service: Service) -> None:
    @app.get("/health")
    async def health() -> dict[str, Any]:
        return service.health()

    def describe() -> dict[str, Any]:
        return {
            "id": service.model_id,
            "object": "model",
            "created": int(service.started),
            "owned_by": "gideon-cd",
            "prompt_format": getattr(service.model, "prompt_format", None),
            "domains": list(getattr(service.model, "domains", None) or []),
        }

    @app.get("/v1/models")
    async def models() -> dict[str, Any]:
        return {"object": "list", "data": [describe()]}

    @app.get("/v1/models/{requested:path}")
    async def one_model(requested: str) -> dict[str, Any]:
        check_requested_model(requested, service.model_id)
        return describe()


async def _plan_response(service: Service, request: Request, job: Job, deadline: float) -> Response:
    """The plan as server-sent events (one per action, then the result) when asked for, else one JSON result."""
    outcomes = service.outcomes(request, job, deadline)
    if _wants_events(request):
        first = await _first(outcomes)
        if first is None:
            return Response(status_code=499)
        return _sse(_plan_events(first, outcomes), service.config.keepalive_s)
    result = await _last(outcomes)
    if result is None:
        return Response(status_code=499)  # the client left; nobody reads this
    return JSONResponse(result.to_dict())


def _add_completion_route(app: FastAPI, service: Service) -> None:
    @app.post("/v1/completions")
    async def completions(request: Request, body: CompletionRequest) -> Response:
        cfg = service.config
        check_requested_model(body.model, service.model_id)
        if body.max_tokens > cfg.max_tokens_limit:
            raise GideonError(f"max_tokens is limited to {cfg.max_tokens_limit}", json_path="$.max_tokens")
        deadline = time.monotonic() + cfg.request_timeout
        prompt = str(body.prompt)

        def work(emit: Callable[[Any], None], stop_event: Any) -> Any:
            with service.solo(stop_event):
                return complete(service.model, body, stop_event=stop_event, deadline=deadline, emit=emit)

        job = await service.start(request, work, wait_s=cfg.request_timeout)
        outcomes = service.outcomes(request, job, deadline)
        head = {
            "id": f"cmpl-{uuid.uuid4().hex}",
            "object": "text_completion",
            "created": int(time.time()),
            "model": service.model_id,
        }
        if body.stream:
            first = await _first(outcomes)
            if first is None:
                return Response(status_code=499)
            return _sse(_completion_chunks(head, first, outcomes, prompt if body.echo else ""), cfg.keepalive_s)
        done = await _last(outcomes)
        if done is None:
            return Response(status_code=499)
        text = (prompt if body.echo else "") + done.text
        choice = {"text": text, "index": 0, "logprobs": None, "finish_reason": done.finish_reason}
        return JSONResponse({**head, "choices": [choice], "usage": _usage(done)})


def _validate(body: ValidateRequest) -> dict[str, Any]:
    task = load_request_task(body.domain, body.domain_name, body.problem)
    sim = Simulator(task)
    state = state_from_atoms(task, body.state, where="$.state") if body.state is not None else None
    report = replay(sim, list(parse_plan(body.plan).steps), state)
    return {"summary": report.summary(), **report.to_dict()}


def _wants_events(request: Request) -> bool:
    return "text/event-stream" in request.headers.get("accept", "").lower()


async def _first(outcomes: AsyncIterator[tuple[str, Any]]) -> tuple[str, Any] | None:
    """The first real outcome (errors raise here, before any header is sent), or None if the client left."""
    async for got in outcomes:
        if got[0] != "tick":
            return got
    return None


async def _last(outcomes: AsyncIterator[tuple[str, Any]]) -> Any | None:
    """The job's final value (errors raise here), or None if the client left."""
    try:
        async for kind, value in outcomes:
            if kind == "done":
                return value
        return None
    finally:
        await outcomes.aclose()


def _event(kind: str, data: dict[str, Any]) -> str:
    return f"event: {kind}\ndata: {json.dumps({'type': kind, **data})}\n\n"


async def _plan_events(first: tuple[str, Any], outcomes: AsyncIterator[tuple[str, Any]]) -> AsyncIterator[str | None]:
    """SSE text: one ``action`` event per planned step, then one ``result`` event (or ``error``)."""

    async def all_outcomes():
        yield first
        async for got in outcomes:
            yield got

    try:
        async for kind, value in all_outcomes():
            if kind == "tick":
                yield None
            elif kind == "item":
                yield _event("action", {**value.to_dict(), "time": time.time()})
            else:
                yield _event("result", {**value.to_dict(), "time": time.time()})
    except Exception as exc:
        yield _event("error", _error_json(exc))  # {"type": "error", "error": {"type", "message", ...}}
    finally:
        await outcomes.aclose()


async def _completion_chunks(
    head: dict[str, Any], first: tuple[str, Any], outcomes: AsyncIterator[tuple[str, Any]], echo: str
) -> AsyncIterator[str | None]:
    """OpenAI-style streamed completion: text chunks, a last chunk with ``finish_reason``, ``data: [DONE]``."""

    def chunk(text: str, finish: str | None = None, **extra: Any) -> str:
        choice = {"text": text, "index": 0, "logprobs": None, "finish_reason": finish}
        return f"data: {json.dumps({**head, 'choices': [choice], **extra})}\n\n"

    async def all_outcomes():
        yield first
        async for got in outcomes:
            yield got

    try:
        if echo:
            yield chunk(echo)
        async for kind, value in all_outcomes():
            if kind == "tick":
                yield None
            elif kind == "item":
                yield chunk(value)
            else:
                yield chunk("", value.finish_reason, usage=_usage(value))
        yield "data: [DONE]\n\n"
    except Exception as exc:
        yield f"data: {json.dumps(_error_json(exc))}\n\n"
    finally:
        await outcomes.aclose()


def _sse(events: AsyncIterator[str | None], keepalive_s: float) -> StreamingResponse:
    """Stream ``events`` as text/event-stream; a ``None`` (nothing new) becomes a comment every ``keepalive_s``."""

    async def body():
        last = time.monotonic()
        async for text in events:
            now = time.monotonic()
            if text is None:
                if now - last < keepalive_s:
                    continue
                text = ": keep-alive\n\n"
            last = now
            yield text

    headers = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
    return StreamingResponse(body(), media_type="text/event-stream", headers=headers)


def _usage(completion: Any) -> dict[str, int]:
    return {
        "prompt_tokens": completion.prompt_tokens,
        "completion_tokens": completion.completion_tokens,
        "total_tokens": completion.prompt_tokens + completion.completion_tokens,
    }


def _error_json(exc: BaseException) -> dict[str, Any]:
    if isinstance(exc, GideonError) and not isinstance(exc, InternalError):
        return client_error_body(exc)
    return error_body("InternalError", internal_message(exc))


def _add_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(GideonError)
    async def user_error(_request: Request, exc: GideonError) -> JSONResponse:
        return JSONResponse(client_error_body(exc), status_code=400)

    @app.exception_handler(InternalError)  # more specific than GideonError: not the user's fault
    async def internal_error(_request: Request, exc: InternalError) -> JSONResponse:
        return JSONResponse(error_body("InternalError", internal_message(exc)), status_code=500)

    @app.exception_handler(StarletteHTTPException)  # unknown paths, wrong methods: the one error shape
    async def http_error(_request: Request, exc: StarletteHTTPException) -> JSONResponse:
        kind = {404: "NotFound", 405: "MethodNotAllowed"}.get(exc.status_code, "HTTPError")
        return JSONResponse(error_body(kind, str(exc.detail)), status_code=exc.status_code, headers=exc.headers)

    @app.exception_handler(RequestValidationError)
    async def bad_body(_request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = exc.errors()
        first = errors[0] if errors else {"loc": (), "msg": "invalid request"}
        where = json_path(tuple(first.get("loc", ())))
        message = first.get("msg", "invalid request")
        return JSONResponse(
            error_body("InvalidRequest", f"{where}: {message}", json_path=where, errors=len(errors)), status_code=400
        )

    @app.exception_handler(Overloaded)
    async def overloaded(_request: Request, exc: Overloaded) -> JSONResponse:
        headers = {"Retry-After": str(exc.retry_after_s)}
        return JSONResponse(error_body("Overloaded", exc.message), status_code=exc.status, headers=headers)

    @app.exception_handler(UnknownModel)
    async def unknown_model(_request: Request, exc: UnknownModel) -> JSONResponse:
        body = error_body("NotFound", exc.message, code="model_not_found", json_path="$.model")
        return JSONResponse(body, status_code=404)

    @app.exception_handler(ClientGone)
    async def gone(_request: Request, _exc: ClientGone) -> Response:
        return Response(status_code=499)  # nginx's "client closed request"; nobody reads it

    @app.exception_handler(GenerationStuck)
    async def stuck(_request: Request, exc: GenerationStuck) -> JSONResponse:
        return JSONResponse(error_body("Timeout", str(exc)), status_code=504)
