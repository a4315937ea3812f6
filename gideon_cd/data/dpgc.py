"""Load and check a DPGC file (Domain-Problem Generation Configuration) before anything is drawn.

Three layers, each error a :class:`~gideon_cd.errors.ConfigError` that names its
place: JSON syntax (line and column), the JSON Schema in ``dpgc/schema.json``
(JSON path such as ``predicates_pools.grasped.grasp.args[1]``; both
:mod:`gideon_cd.data.dpgc_json`), then the domain: predicate names, arities, argument
types, sync tags, mutex capacity, mutex probabilities and the constant PDDL text
(:mod:`gideon_cd.data.dpgc_compiler`). The result is a compiled :class:`DPGC`
(:mod:`gideon_cd.data.dpgc_types`, whose names import from here too) that
:mod:`gideon_cd.data.generator` draws from without further checks.

Where ``DPGC.md`` leaves room, the generator does this:

- a plain reference to a sequential pool takes the pool's objects in order,
  starting again at the first object for each predicate of a predicate pool
  (so ``in-hand links`` and ``grasp grippers links`` pair up);
- sync tags are local to one instantiation of a predicate pool and shared by
  every pool that uses the tag; the base is drawn over the pool of its first
  use, among the bases that keep every shifted index legal;
- mutex holds per problem, across init and goal; one mutex object is the same
  draw when the same tag reaches it again;
- the j-th instance of a predicate counts whether or not its probability kept it;
- **ext** ``ring: false`` on an object pool: sync-tag indices do not wrap (two
  adjacent links are never ``link4 link1``); overlapping pools may give one
  object a type and a subtype, and it is declared with the subtype.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from gideon_cd.data.dpgc_compiler import DPGCCompiler
from gideon_cd.data.dpgc_json import check_schema, read_json, schema
from gideon_cd.data.dpgc_types import (
    DPGC,
    ArgRef,
    ObjectPool,
    PredicatePool,
    PredicateSpec,
    StateSpec,
    tag_offsets,
)
from gideon_cd.pddl.source import Source, declared_name
from gideon_cd.pddl.task import Task, task_from_sources
from gideon_cd.resources import dpgc_dir

__all__ = [
    "DPGC",
    "ArgRef",
    "ObjectPool",
    "PredicatePool",
    "PredicateSpec",
    "StateSpec",
    "bundled_config",
    "load_domain",
    "load_dpgc",
    "scaled_sizes",
    "schema",
    "tag_offsets",
]


def load_domain(domain: Task | str | os.PathLike) -> Task:
    """The domain alone (a file path, or the domain of a loaded Task), as a :class:`Task` with no problem objects."""
    source = Source(domain.domain_text, domain.domain_file) if isinstance(domain, Task) else None
    source = source or Source.from_file(domain, "domain")
    name, _ = declared_name(source, "domain")
    problem = f"(define (problem dpgc-domain-check) (:domain {name or 'd'}) (:objects) (:init) (:goal (and)))"
    return task_from_sources(source, Source.from_text(problem, "problem", "<dpgc-domain-check>"))


def load_dpgc(path: str | Path | dict, domain: Task | str | os.PathLike) -> DPGC:
    """Read ``path`` (a DPGC file, or an already parsed dict), check it against ``domain`` and compile it."""
    domain_task = load_domain(domain)
    if isinstance(path, dict):
        data, file, digest = path, "<dpgc>", hashlib.sha256(json.dumps(path, sort_keys=True).encode()).hexdigest()
    else:
        data, file, digest = read_json(Path(path))
    check_schema(data, file)
    return DPGCCompiler(data, file, domain_task).compile(digest)


def bundled_config(domain_name: str) -> Path:
    """``dpgc/<name>.json`` for a bundled domain."""
    return dpgc_dir() / f"{domain_name}.json"


def scaled_sizes(config: dict, factor: float) -> dict:
    """A copy of the config ``config`` (its JSON) with every ranged pool fixed at ``factor`` x its largest count.

    How problems larger than a model's training problems are drawn from the same config
    (``bench/eval_domains.py``): the structure stays, only the counts grow.
    """
    scaled = json.loads(json.dumps(config))
    for pool in scaled["objects_pools"].values():
        count = pool.get("count")
        if isinstance(count, list):
            pool["count"] = max(1, round(count[1] * factor))
    return scaled
