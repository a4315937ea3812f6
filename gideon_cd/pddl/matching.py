"""Recognise a known domain in someone else's copy of it, and move problems and plans between the two.

Other people's copies of a bundled domain differ from ours in the names of predicates, actions,
parameters, types and constants, in case, in the order of everything (predicates, actions,
parameters, arguments, conjuncts, effects), and in typing: an untyped domain is also written with
``- object`` or with one user type everywhere. :func:`match_domain` recognises a domain by its
structure alone. Each domain is encoded as a labelled hypergraph, and a bijection between the
two graphs that maps every fact onto a fact is searched by colour refinement
(:mod:`gideon_cd.pddl.domain_graph`). Such a bijection *is* the renaming: it maps each predicate
to a known predicate and each argument position to a position (the argument permutation), each
action to an action and each parameter to a parameter, and the types and constants. Matching is
exact: every action's precondition and effects correspond under the maps. A domain whose type
predicates (``(ball ?b)``) play the part of types stays distinct from a typed copy.

The records are in :mod:`gideon_cd.pddl.renaming`; :func:`canonical_task`
(:mod:`gideon_cd.pddl.canonical`) rewrites a user's problem into the known domain's names with
canonical object names, and its :class:`Renaming` maps the plan back. All of them import from
here too.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

from gideon_cd.pddl.canonical import canonical_object_names, canonical_task, renamed_problem
from gideon_cd.pddl.domain_graph import (
    SEARCH_BUDGET,
    Isomorphism,
    domain_graph_of,
    match_from,
    signature_types,
    type_map,
)
from gideon_cd.pddl.renaming import DomainMatch, Renaming, SymbolMap
from gideon_cd.pddl.sized_cache import DOMAIN_CACHE_BYTES, SizedCache
from gideon_cd.pddl.source import Source, declared_name
from gideon_cd.pddl.task import DOMAIN_BYTES_PER_CHAR, Task, task_from_sources
from gideon_cd.resources import bundled_domains, domain_path

__all__ = [
    "SEARCH_BUDGET",
    "DomainMatch",
    "Renaming",
    "SymbolMap",
    "canonical_object_names",
    "canonical_task",
    "domain_from_text",
    "known_domains",
    "match_domain",
    "renamed_problem",
    "signature_types",
]

# (file name, domain text) -> the candidate loaded with an empty problem
_CANDIDATES: SizedCache[tuple[str, str], Task] = SizedCache(DOMAIN_CACHE_BYTES)


def known_domains(own: Mapping[str, str] | None = None) -> dict[str, Path | Task]:
    """The bundled domains by name (``domains/<name>/domain.pddl``), the default candidates, then
    ``own`` (name -> domain text: a model's domains that are not bundled), loaded as domains."""
    bundled: dict[str, Path | Task] = {name: domain_path(name) for name in bundled_domains()}
    return {**bundled, **{name: domain_from_text(text) for name, text in (own or {}).items()}}


def match_domain(
    task: Task, candidates: Mapping[str, Task | str | os.PathLike] | None = None, *, budget: int = SEARCH_BUDGET
) -> DomainMatch | None:
    """The first candidate whose domain is ``task``'s domain up to renaming, with the renaming; else ``None``.

    ``candidates`` maps a name (reported as :attr:`DomainMatch.domain`) to a loaded :class:`Task`
    (only its domain counts) or a domain file or text; by default the bundled domains, by name.
    They are tried in their mapping's order, a candidate with the very same domain text first.
    Only ``task``'s domain is read, never its problem.
    """
    chosen = known_domains() if candidates is None else candidates
    text = _lines(task.domain_text)
    for name, c in chosen.items():  # the very same text: parse that candidate only (tarski takes ~0.1 s a domain)
        if _lines(_candidate_text(c)) == text:
            return _identity_match(name, task, _domain_task(c))
    known = {name: _domain_task(c) for name, c in chosen.items()}
    user = domain_graph_of(task)
    for name, candidate in known.items():
        target = domain_graph_of(candidate)
        if user.summary != target.summary:
            continue
        bijection = Isomorphism(user.graph, target.graph, budget).find()
        if bijection is not None:
            return match_from(name, task, candidate, user, target, bijection)
    return None


_EMPTY_PROBLEM = "(define (problem empty) (:domain {name}) (:objects) (:init) (:goal (and)))"


def _lines(text: str) -> str:
    """``text`` with Windows or old Mac line ends as ``\n``: a copy saved by another editor is the very same text."""
    return text.replace("\r\n", "\n").replace("\r", "\n")


def _candidate_text(candidate: Task | str | os.PathLike) -> str:
    return candidate.domain_text if isinstance(candidate, Task) else Source.from_file(candidate, "domain").text


def _domain_task(candidate: Task | str | os.PathLike) -> Task:
    """A candidate domain as a :class:`Task` (a domain file is loaded with an empty problem)."""
    if isinstance(candidate, Task):
        return candidate
    return _domain_only(Source.from_file(candidate, "domain"))


def domain_from_text(text: str, where: str = "<domain>") -> Task:
    """A domain given as PDDL text, as a candidate for :func:`match_domain` (loaded once per text)."""
    return _domain_only(Source.from_text(text, "domain", name=where))


def _domain_only(source: Source) -> Task:
    """The domain of ``source`` loaded with an empty problem, once per (name, text)."""

    def load() -> Task:
        name, _ = declared_name(source, "domain")
        empty = Source.from_text(_EMPTY_PROBLEM.format(name=name or "unnamed"), "problem")
        return task_from_sources(source, empty)

    return _CANDIDATES.get_or_make((source.name, source.text), load, lambda _: DOMAIN_BYTES_PER_CHAR * len(source.text))


def _identity_match(name: str, task: Task, known: Task) -> DomainMatch:
    def same(symbols: Mapping[str, Sequence]) -> dict[str, SymbolMap]:
        return {s: SymbolMap(s, tuple(range(len(args)))) for s, args in symbols.items()}

    graph = domain_graph_of(known)
    relevant = {t: t for t in graph.type_ids}
    return DomainMatch(
        domain=name,
        predicates=same(task.predicates),
        actions=same({a.name: a.parameters for a in task.actions}),
        types=type_map(task, relevant, graph.single_type),
        constants={c: c for c in task.domain_constants},
        canonical=known,
    )
