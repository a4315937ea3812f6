"""The compiled DPGC: the records :func:`gideon_cd.data.dpgc.load_dpgc` builds and the generator draws from.

Every record holds only checked values (types, arities, counts, tags), and the JSON path it
came from, so a draw that goes wrong still names its place in the file.
"""

from __future__ import annotations

from dataclasses import dataclass

from gideon_cd.data.samplers import Structure
from gideon_cd.pddl.logic import Formula, GroundAtom
from gideon_cd.pddl.task import Task


@dataclass(frozen=True)
class ObjectPool:
    """A named set of objects of one type; ``names`` lists them for the largest count."""

    name: str
    object_type: str
    names: tuple[str, ...]
    count: tuple[int, int]
    mutex: bool
    sequential: bool
    ring: bool
    path: str
    count_of: str | None = None
    """**ext**: the pool whose drawn size this pool's size follows, plus a number drawn from ``count_add``."""
    count_add: tuple[int, int] = (0, 0)


@dataclass(frozen=True)
class ArgRef:
    """One argument of a predicate template: an object pool, optionally a sync tag and a shift."""

    pool: str
    tag: str | None
    offset: int
    path: str


@dataclass(frozen=True)
class PredicateSpec:
    predicate: str
    count: tuple[int, int]
    args: tuple[ArgRef, ...]
    probability: float
    path: str


@dataclass(frozen=True)
class PredicatePool:
    name: str
    predicates: tuple[PredicateSpec, ...]


@dataclass(frozen=True)
class StateSpec:
    """The predicate pools of ``init_state`` or ``goal_state``: always-on pools, then mutex groups."""

    pools: tuple[str, ...]
    mutex_groups: tuple[tuple[tuple[str, ...], tuple[float, ...]], ...]
    structures: tuple[str, ...] = ()
    """**ext**: the structures whose facts this state gets."""


@dataclass(frozen=True, eq=False)
class DPGC:
    """A validated, compiled DPGC file, bound to the domain it was checked against."""

    file: str
    sha256: str
    raw: dict
    problem_prefix: str
    domain_name: str
    objects_pools: dict[str, ObjectPool]
    object_types: dict[str, str]
    predicates_pools: dict[str, PredicatePool]
    constant_initial_state: str
    constant_goal_state: str
    constant_init: tuple[GroundAtom, ...]
    constant_goal: tuple[Formula, ...]
    init_state: StateSpec
    goal_state: StateSpec
    structures: tuple[Structure, ...]
    """**ext**: every structure, in the order they are drawn (see :mod:`gideon_cd.data.samplers`)."""
    allow_trivial: bool
    require_solvable: bool
    domain: Task


def tag_offsets(
    pool: PredicatePool, objects: dict[str, ObjectPool], counts: dict[str, int]
) -> dict[str, dict[str, tuple[set[int], str]]]:
    """For each sync tag of ``pool``: per object pool, the index offsets from the base it takes, and its first use.

    The j-th instance of a predicate takes offset ``j + k`` from a sequential pool and ``k`` otherwise.
    """
    result: dict[str, dict[str, tuple[set[int], str]]] = {}
    for spec in pool.predicates:
        n = counts[spec.path]
        if n == 0:
            continue
        for ref in spec.args:
            if ref.tag is None:
                continue
            per_pool = result.setdefault(ref.tag, {})
            offsets, first = per_pool.setdefault(ref.pool, (set(), ref.path))
            steps = range(n) if objects[ref.pool].sequential else range(1)
            offsets.update(ref.offset + j for j in steps)
    return result
