"""Turn a request's domain and problem into a checked :class:`Task`.

Request fields are always PDDL *text* (read with the text API, never opened as
a path: a client cannot make the server read its files); a bundled domain is
named by ``domain_name``, and its errors name it so (``<domain joint_bar>``),
never by its path on the server. Everything here raises :class:`GideonError`
with a file/line/column (PDDL) or a JSON path (the request body), which the
service answers with 400, its text as an HTTP client should read it
(:func:`client_error_body`). A replanning state is built by
:func:`gideon_cd.pddl.state.state_from_atoms`, like ``plan(initial_state=...)``.
"""

from __future__ import annotations

from typing import Any

from gideon_cd.errors import GideonError
from gideon_cd.pddl.source import Source
from gideon_cd.pddl.task import Task, task_from_sources
from gideon_cd.resources import bundled_domains, domain_path
from gideon_cd.service.schemas import gideon_error_body

# What the library's messages tell a CLI or Python user to do, and the request field that does it over HTTP.
HTTP_HINTS = (("pass --any-domain (any_domain=True)", 'set "any_domain": true in the request'),)


def resolve_domain(domain: str | None, domain_name: str | None) -> Source:
    """The request's domain text, or the bundled domain called ``domain_name``."""
    if domain is not None:
        return Source.from_text(domain, "domain")
    known = bundled_domains()
    if domain_name not in known:
        names = ", ".join(known) or "none"
        raise GideonError(f"unknown bundled domain {domain_name!r} (bundled: {names})", json_path="$.domain_name")
    return Source.from_text(domain_path(domain_name).read_text(), "domain", f"<domain {domain_name}>")


def load_request_task(domain: str | None, domain_name: str | None, problem: str) -> Task:
    """Parse the request's domain and problem; PDDL errors keep their location in ``<domain>``/``<problem>``."""
    return task_from_sources(resolve_domain(domain, domain_name), Source.from_text(problem, "problem"))


def client_error_body(exc: GideonError) -> dict[str, Any]:
    """The error body of ``exc`` for an HTTP client: the CLI's flags in its text become request fields."""
    body = gideon_error_body(exc)
    error = body["error"]
    for key in ("message", "detail"):
        if isinstance(error.get(key), str):
            for cli, http in HTTP_HINTS:
                error[key] = error[key].replace(cli, http)
    return body
