"""Request bodies of the planning service, and the one error body every endpoint returns."""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from gideon_cd.decoding.modes import DEFAULT_MODE, Mode
from gideon_cd.errors import GideonError
from gideon_cd.lm.options import DEFAULT_MAX_NODES, DEFAULT_TIME_LIMIT, FALLBACKS, PlanOptions
from gideon_cd.pddl.budget import DEFAULT_MAX_GROUNDING


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)  # strict: a bool is no int (max_steps: true), nor "1" one


class _TaskSource(_Strict):
    """A domain (PDDL text, or the name of a bundled domain) and a problem (PDDL text)."""

    domain: str | None = Field(None, description="domain PDDL text")
    domain_name: str | None = Field(None, description="name of a bundled domain, e.g. joint_bar")
    problem: str = Field(..., description="problem PDDL text")

    @model_validator(mode="after")
    def _one_domain(self) -> _TaskSource:
        if (self.domain is None) == (self.domain_name is None):
            raise ValueError("give exactly one of 'domain' (PDDL text) and 'domain_name' (a bundled domain)")
        return self


class PlanRequest(_TaskSource):
    """A plan request: the task, the model, the mode, the state to plan from, and the plan's options.

    Every field named after a :class:`~gideon_cd.lm.options.PlanOptions` field is that option
    (:meth:`plan_options`); ``model.generate`` options are not offered over HTTP.
    """

    model: str | None = Field(None, description="the served model's id (see /v1/models); any other gets 404")
    mode: Mode = Field(DEFAULT_MODE, strict=False)  # the enum from its JSON string
    max_steps: int = Field(200, ge=1)
    temperature: float = Field(0.0, ge=0.0, le=5.0)
    state: list[str] | None = Field(
        None, description="ground atoms such as '(in-centre joint1)' to plan from instead of the initial state"
    )
    time_limit: float | None = Field(
        DEFAULT_TIME_LIMIT,
        gt=0,
        description=f"seconds (default {DEFAULT_TIME_LIMIT:g}; null: the server's --request-timeout, "
        "which caps it in any case)",
    )
    fallback: Literal[FALLBACKS] | None = Field(  # type: ignore[valid-type]  # the names in FALLBACKS
        FALLBACKS[0],
        description="state mode: where the model's walk ends short of the goal (step limit, dead end, no "
        "progress, half the time limit spent), this search plans on from where it ended in the time left; "
        "null: the model alone",
    )
    restart_search: bool | None = Field(
        None,
        description="with the fallback: where the walk ended in a dead end, search again from the start (the "
        "steps sent are then no prefix of the plan); default: a JSON answer does, a stream of events does not",
    )
    anytime: bool = Field(
        False,
        description="search mode only: after the first plan, search on for shorter ones until the time limit "
        "(or the end of the search space); the shortest is returned, the plans found in the result's search",
    )
    any_domain: bool = Field(
        False, description="plan a domain the model was not trained on (its steps stay executable, not purposeful)"
    )
    stop_at_goal: bool = Field(True, description="state mode: the plan ends at the first state where the goal holds")
    avoid_loops: bool = Field(True, description="state mode: no action back to a state the plan already visited")
    max_nodes: int = Field(DEFAULT_MAX_NODES, ge=0, description="search mode: the nodes it expands at most")
    helpful_pruning: bool = Field(
        True, description="state mode, a model with a helpful line: the model chooses among the helpful actions"
    )
    max_grounding: int = Field(
        DEFAULT_MAX_GROUNDING, ge=1, description="ground actions at most; a larger problem is refused (400) at once"
    )
    shorten: bool | None = Field(
        None,
        description="a solved plan's result leaves out the actions its goal does not need (its shortened_from "
        "counts the actions written); default: a JSON answer is shortened, as plan() shortens, and a stream of "
        "server-sent events is not, as stream_plan() does not, so its result holds the steps it sent",
    )

    def plan_options(self, time_limit: float | None) -> PlanOptions:
        """The request's plan options, its time limit as the server caps it (``time_limit``)."""
        named = ({f.name for f in dataclasses.fields(PlanOptions)} & set(type(self).model_fields)) - {"time_limit"}
        return PlanOptions(**{name: getattr(self, name) for name in named}, time_limit=time_limit)


class ValidateRequest(_TaskSource):
    plan: str = Field(..., description="plan text, one '(action args)' per line")
    state: list[str] | None = Field(None, description="ground atoms to replay the plan from (as in PlanRequest)")


class CompletionRequest(BaseModel):
    """The subset of OpenAI's ``/v1/completions`` body that a single local model can honour."""

    model_config = ConfigDict(extra="ignore", strict=True)  # OpenAI clients send fields we do not use (user...)

    model: str | None = None
    prompt: str | list[str]
    max_tokens: int = Field(256, ge=1)
    temperature: float = Field(1.0, ge=0.0, le=5.0)
    top_p: float = Field(1.0, gt=0.0, le=1.0)
    stream: bool = False
    stop: str | list[str] | None = None
    n: int = Field(1, ge=1, le=1)
    echo: bool = False
    seed: int | None = None

    @model_validator(mode="after")
    def _one_prompt(self) -> CompletionRequest:
        if isinstance(self.prompt, list):
            if len(self.prompt) != 1:
                raise ValueError("this server completes one prompt per request")
            self.prompt = self.prompt[0]
        return self

    @property
    def stop_strings(self) -> list[str]:
        stops = [self.stop] if isinstance(self.stop, str) else list(self.stop or [])
        return [s for s in stops if s]


def error_body(kind: str, message: str, **where: Any) -> dict[str, Any]:
    """``{"error": {"type", "message", ...location}}``; also what OpenAI clients expect."""
    return {"error": {"type": kind, "message": message, **{k: v for k, v in where.items() if v is not None}}}


def gideon_error_body(exc: GideonError, field: str | None = None) -> dict[str, Any]:
    """The body for a user error, with its file/line/column or JSON path."""
    return error_body(
        type(exc).__name__,
        exc.message,
        file=exc.file,
        line=exc.line,
        column=exc.column,
        json_path=exc.json_path,
        field=field,
        detail=str(exc),
    )


def json_path(loc: tuple[Any, ...]) -> str:
    """Pydantic's error location as a JSON path, e.g. ``$.state[2]``."""
    path = "$"
    for part in loc:
        if part == "body":
            continue
        path += f"[{part}]" if isinstance(part, int) else f".{part}"
    return path
