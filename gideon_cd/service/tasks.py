"""Turn a request's domain, problem and replanning state into a checked :class:`Task` and ground atoms.

Everything here raises :class:`GideonError` with a file/line/column (PDDL) or a
JSON path (the request body), which the service answers with 400.
"""

from __future__ import annotations

from pathlib import Path

from gideon_cd.errors import GideonError, PlanSyntaxError
from gideon_cd.pddl.plan_text import parse_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import Task, load_task
from gideon_cd.resources import bundled_domains, domain_path

GroundAtom = tuple[str, ...]


def as_text(text: str) -> str:
    """Request text that the core loaders can only ever read as text, never as a file path.

    They take a string without a newline for a path; a client of the service
    must not be able to make the server open its files.
    """
    return text if text.endswith("\n") else text + "\n"


def resolve_domain(domain: str | None, domain_name: str | None) -> str | Path:
    """The domain PDDL text, or the path of the bundled domain called ``domain_name``."""
    if domain is not None:
        return as_text(domain)
    known = bundled_domains()
    if domain_name not in known:
        names = ", ".join(known) or "none"
        raise GideonError(f"unknown bundled domain {domain_name!r} (bundled: {names})", json_path="$.domain_name")
    return domain_path(domain_name)


def load_request_task(domain: str | None, domain_name: str | None, problem: str) -> Task:
    """Parse the request's domain and problem; PDDL errors keep their location in ``<domain>``/``<problem>``."""
    return load_task(resolve_domain(domain, domain_name), as_text(problem))


def parse_state(task: Task, atoms: list[str]) -> frozenset[GroundAtom]:
    """Ground atoms like ``"(in-centre joint1)"`` as a state of ``task``, with the problem's static facts.

    The client describes what holds *now*. Static facts (predicates no action
    changes, such as connectivity) cannot have changed since the problem was
    written, so they are taken from the problem whether or not the client repeats
    them; every other fact holds only if listed.
    """
    sim = Simulator(task)
    state: set[GroundAtom] = set()
    for i, text in enumerate(atoms):
        where = f"$.state[{i}]"
        try:
            steps = parse_plan(as_text(text if "(" in text else f"({text})")).steps
        except PlanSyntaxError as exc:
            raise GideonError(f"not a ground atom: {text!r} ({exc.message})", json_path=where) from None
        if len(steps) != 1:
            raise GideonError(f"expected one ground atom such as '(pred obj ...)', got {text!r}", json_path=where)
        name, args = steps[0].action.name, steps[0].action.args
        if name not in task.predicates:
            raise GideonError(f"unknown predicate '{name}'", json_path=where)
        types = task.predicates[name]
        if len(args) != len(types):
            raise GideonError(f"'{name}' takes {len(types)} argument(s), got {len(args)}", json_path=where)
        for position, (arg, typ) in enumerate(zip(args, types), 1):
            if arg not in task.objects and arg not in task.domain_constants:
                raise GideonError(f"unknown object '{arg}' (argument {position})", json_path=where)
            if arg not in sim.typed_objects(typ):
                raise GideonError(f"argument {position} of '{name}' must be of type {typ}: '{arg}'", json_path=where)
        state.add((name, *args))
    static = task.static_predicates
    return frozenset(state | {atom for atom in task.init if atom[0] in static})
