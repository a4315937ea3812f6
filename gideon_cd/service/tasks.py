"""Turn a request's domain and problem into a checked :class:`Task`.

Request fields are always PDDL *text* (read with the text API, never opened as
a path: a client cannot make the server read its files); a bundled domain is
named by ``domain_name``. Everything here raises :class:`GideonError` with a
file/line/column (PDDL) or a JSON path (the request body), which the service
answers with 400. A replanning state is built by
:func:`gideon_cd.pddl.state.state_from_atoms`, like ``plan(initial_state=...)``.
"""

from __future__ import annotations

from gideon_cd.errors import GideonError
from gideon_cd.pddl.source import Source
from gideon_cd.pddl.task import Task, task_from_sources
from gideon_cd.resources import bundled_domains, domain_path


def resolve_domain(domain: str | None, domain_name: str | None) -> Source:
    """The request's domain text, or the bundled domain called ``domain_name``."""
    if domain is not None:
        return Source.from_text(domain, "domain")
    known = bundled_domains()
    if domain_name not in known:
        names = ", ".join(known) or "none"
        raise GideonError(f"unknown bundled domain {domain_name!r} (bundled: {names})", json_path="$.domain_name")
    return Source.from_file(domain_path(domain_name), "domain")


def load_request_task(domain: str | None, domain_name: str | None, problem: str) -> Task:
    """Parse the request's domain and problem; PDDL errors keep their location in ``<domain>``/``<problem>``."""
    return task_from_sources(resolve_domain(domain, domain_name), Source.from_text(problem, "problem"))
