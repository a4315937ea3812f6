"""Structural samplers: the parts of a problem that DPGC's object and predicate pools cannot express.

Pools draw facts independently, which is right for "each ball starts in a random
room" and wrong for "blocks form towers", "floors are totally ordered", "a corridor
runs one way" or "every city has one airport and one truck". A DPGC ``structures``
entry (**ext**, see ``dpgc/schema.json``) names one of the samplers below and the
object pools and predicates it works on; each draw of a problem runs the structures
its ``init_state``/``goal_state`` list, in the order the config gives them.

A sampler sees the objects each pool holds in this problem (pools are sized per
problem, so one config draws problems of many sizes), returns ground facts, and may
define a *derived pool* (``airports``: the one location per city that
``pick_per_group`` chose) that later predicate pools and samplers draw from like any
other pool. Samplers are domain-agnostic: they know object lists and predicate
names, never a domain's meaning.

=================  =========================================================================
``towers``         a uniformly random forest of towers over the objects: ``on(x, y)``,
                   optionally ``base(x)`` for bottoms and ``top(x)`` for tops
``chain``          ``p(o1, o2), p(o2, o3), ...`` over the objects in pool order (or shuffled)
``order``          ``p(oi, oj)`` for every ``i < j``: a strict total order (pool order or shuffled)
``partition``      every item into one group, every group at least ``min_per_group`` items:
                   ``p(item, group)``
``pick_per_group`` one item of each group of a partition, as a derived pool (and ``p(item)``)
``place_per_group`` the k-th object at a random item of its own group: ``p(object, item)``
``place``          every object at a random member of the target pools: ``p(object, target)``;
                   ``distinct`` gives each object its own target, ``unlike`` names an earlier
                   ``place`` structure whose target each object must not get again
``each``           ``p(o)`` for every object of the pools
=================  =========================================================================
"""

from __future__ import annotations

import bisect
import itertools
import math
import random
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from gideon_cd.pddl.logic import GroundAtom

Objects = Mapping[str, Sequence[str]]
"""The objects of each pool (and each derived pool) in the problem being drawn, in pool order."""


class SamplerRefusal(Exception):
    """This draw cannot satisfy a sampler (a partition with more groups than items, say): draw again."""


@dataclass(frozen=True)
class SamplerResult:
    """What one structure adds to a problem: facts, derived pools, and groups other samplers may use."""

    facts: tuple[GroundAtom, ...] = ()
    pools: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    groups: tuple[tuple[str, tuple[str, ...]], ...] = ()
    placements: Mapping[str, str] = field(default_factory=dict)
    """Where each object was put (``place``), for a later ``unlike``."""


@dataclass(frozen=True)
class Structure:
    """One compiled ``structures`` entry: its name, sampler, parameters and JSON path."""

    name: str
    sampler: str
    params: Mapping[str, object]
    path: str


@dataclass
class StructureDraw:
    """The structures drawn so far for one problem: derived pools and partitions, by structure name."""

    objects: dict[str, tuple[str, ...]]
    groups: dict[str, tuple[tuple[str, tuple[str, ...]], ...]] = field(default_factory=dict)
    placements: dict[str, dict[str, str]] = field(default_factory=dict)

    def run(self, structure: Structure, rng: random.Random) -> tuple[GroundAtom, ...]:
        """Draw ``structure`` into this problem; its derived pools become visible to what follows."""
        result = SAMPLERS[structure.sampler].draw(self, structure.params, rng)
        self.objects.update(result.pools)
        if result.groups:
            self.groups[structure.name] = result.groups
        if result.placements:
            self.placements[structure.name] = dict(result.placements)
        return result.facts

    def members(self, pools: str | Sequence[str]) -> list[str]:
        """The objects of one pool or of several pools concatenated (each object once, first place kept)."""
        names = [pools] if isinstance(pools, str) else list(pools)
        seen: dict[str, None] = {}
        for name in names:
            for obj in self.objects[name]:
                seen.setdefault(obj, None)
        return list(seen)


# --- the samplers ---------------------------------------------------------------------------


def _ordered(draw: StructureDraw, params: Mapping[str, object], rng: random.Random) -> list[str]:
    items = draw.members(params["objects"])  # type: ignore[arg-type]
    if params.get("shuffle", False):
        rng.shuffle(items)
    return items


def random_forest(items: Sequence[str], rng: random.Random) -> list[list[str]]:
    """A forest of towers (bottom first) over ``items``, uniform over all such forests.

    The number of forests of ``n`` labelled blocks with ``k`` towers is the Lah number
    ``L(n, k) = C(n-1, k-1) n! / k!``. Draw ``k`` with probability ``L(n, k)`` over their
    sum, then a uniform permutation cut at ``k - 1`` uniform places: each unordered forest
    with ``k`` towers arises from exactly ``k!`` (permutation, cuts) pairs, all equally likely.
    """
    n = len(items)
    if n == 0:
        return []
    weights = [math.comb(n - 1, k - 1) * math.factorial(n) // math.factorial(k) for k in range(1, n + 1)]
    k = 1 + weighted_index(weights, rng)
    order = list(items)
    rng.shuffle(order)
    cuts = sorted(rng.sample(range(1, n), k - 1))
    bounds = [0, *cuts, n]
    return [order[a:b] for a, b in zip(bounds, bounds[1:])]


def weighted_index(weights: Sequence[int], rng: random.Random) -> int:
    """An index drawn with probability ``weights[i]`` over their sum, for integer weights of any size.

    Where the sum fits a float this is ``rng.choices``'s own draw (one ``rng.random()`` times the sum,
    bisected into the cumulative sums), so a seed draws what it drew before; past a float's range
    (the Lah numbers of 167 or more blocks) ``rng.choices`` raises OverflowError, and the draw is
    ``rng.randrange`` of the exact integer sum instead: the same distribution.
    """
    cumulative = list(itertools.accumulate(weights))
    total = cumulative[-1]
    if total <= 0:
        raise ValueError("weights must have a positive sum")
    try:
        scale = float(total)
    except OverflowError:
        return bisect.bisect_right(cumulative, rng.randrange(total))
    return bisect.bisect_right(cumulative, rng.random() * scale, 0, len(cumulative) - 1)


def _towers(draw: StructureDraw, params: Mapping[str, object], rng: random.Random) -> SamplerResult:
    facts: list[GroundAtom] = []
    for tower in random_forest(draw.members(params["objects"]), rng):  # type: ignore[arg-type]
        if params.get("base"):
            facts.append((str(params["base"]), tower[0]))
        facts.extend((str(params["on"]), upper, lower) for lower, upper in zip(tower, tower[1:]))
        if params.get("top"):
            facts.append((str(params["top"]), tower[-1]))
    return SamplerResult(tuple(facts))


def _chain(draw: StructureDraw, params: Mapping[str, object], rng: random.Random) -> SamplerResult:
    items = _ordered(draw, params, rng)
    return SamplerResult(tuple((str(params["predicate"]), a, b) for a, b in zip(items, items[1:])))


def _order(draw: StructureDraw, params: Mapping[str, object], rng: random.Random) -> SamplerResult:
    items = _ordered(draw, params, rng)
    pred = str(params["predicate"])
    return SamplerResult(tuple((pred, a, b) for i, a in enumerate(items) for b in items[i + 1 :]))


def _partition(draw: StructureDraw, params: Mapping[str, object], rng: random.Random) -> SamplerResult:
    items = draw.members(params["items"])  # type: ignore[arg-type]
    groups = draw.members(params["groups"])  # type: ignore[arg-type]
    least = int(params.get("min_per_group", 1))  # type: ignore[call-overload]
    if len(items) < least * len(groups) or (items and not groups):
        raise SamplerRefusal
    order = list(items)
    rng.shuffle(order)
    members: dict[str, list[str]] = {g: order[i * least : (i + 1) * least] for i, g in enumerate(groups)}
    for item in order[least * len(groups) :]:
        members[groups[rng.randrange(len(groups))]].append(item)
    rank = {item: i for i, item in enumerate(items)}
    grouped = tuple((g, tuple(sorted(members[g], key=rank.__getitem__))) for g in groups)
    pred = params.get("predicate")
    facts = tuple((str(pred), item, g) for g, its in grouped for item in its) if pred else ()
    return SamplerResult(facts, groups=grouped)


def _pick_per_group(draw: StructureDraw, params: Mapping[str, object], rng: random.Random) -> SamplerResult:
    groups = draw.groups[str(params["partition"])]
    picked = tuple(items[rng.randrange(len(items))] for _, items in groups if items)
    pred = params.get("predicate")
    facts = tuple((str(pred), item) for item in picked) if pred else ()
    return SamplerResult(facts, pools={str(params["pool"]): picked})


def _place_per_group(draw: StructureDraw, params: Mapping[str, object], rng: random.Random) -> SamplerResult:
    objects = draw.members(params["objects"])  # type: ignore[arg-type]
    groups = [items for _, items in draw.groups[str(params["partition"])] if items]
    if len(objects) > len(groups):
        raise SamplerRefusal
    pred = str(params["predicate"])
    return SamplerResult(tuple((pred, obj, items[rng.randrange(len(items))]) for obj, items in zip(objects, groups)))


def _place(draw: StructureDraw, params: Mapping[str, object], rng: random.Random) -> SamplerResult:
    objects = draw.members(params["objects"])  # type: ignore[arg-type]
    targets = draw.members(params["at"])  # type: ignore[arg-type]
    before = draw.placements.get(str(params.get("unlike", "")), {})
    taken: set[str] = set()
    pred = str(params["predicate"])
    facts: list[GroundAtom] = []
    for obj in objects:
        free = [t for t in targets if t not in taken and t != before.get(obj)]
        if not free:
            raise SamplerRefusal
        target = free[rng.randrange(len(free))]
        if params.get("distinct", False):
            taken.add(target)
        facts.append((pred, obj, target))
    return SamplerResult(tuple(facts), placements={f[1]: f[2] for f in facts})


def _each(draw: StructureDraw, params: Mapping[str, object], rng: random.Random) -> SamplerResult:
    pred = str(params["predicate"])
    return SamplerResult(tuple((pred, obj) for obj in draw.members(params["objects"])))  # type: ignore[arg-type]


@dataclass(frozen=True)
class SamplerKind:
    """One sampler: its parameters, which of them name pools, what each predicate's arguments are, its draw.

    ``arguments`` maps a predicate parameter to the parameter each of its arguments comes
    from (``("objects", "at")``: the first argument is one of ``objects``, the second one
    of ``at``; ``partition`` means an item of that partition), so a config can be checked
    against the domain's predicate signatures before anything is drawn.
    """

    draw: Callable[[StructureDraw, Mapping[str, object], random.Random], SamplerResult]
    required: tuple[str, ...]
    optional: tuple[str, ...] = ()
    pool_params: tuple[str, ...] = ()
    arguments: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    defines_pool: str | None = None
    """The parameter that names the derived pool this sampler defines."""
    uses_partition: bool = False


SAMPLERS: dict[str, SamplerKind] = {
    "towers": SamplerKind(
        _towers,
        ("objects", "on"),
        ("base", "top"),
        ("objects",),
        {"on": ("objects", "objects"), "base": ("objects",), "top": ("objects",)},
    ),
    "chain": SamplerKind(
        _chain, ("objects", "predicate"), ("shuffle",), ("objects",), {"predicate": ("objects", "objects")}
    ),
    "order": SamplerKind(
        _order, ("objects", "predicate"), ("shuffle",), ("objects",), {"predicate": ("objects", "objects")}
    ),
    "partition": SamplerKind(
        _partition,
        ("items", "groups"),
        ("predicate", "min_per_group"),
        ("items", "groups"),
        {"predicate": ("items", "groups")},
    ),
    "pick_per_group": SamplerKind(
        _pick_per_group, ("partition", "pool"), ("predicate",), (), {"predicate": ("partition",)}, "pool", True
    ),
    "place_per_group": SamplerKind(
        _place_per_group,
        ("objects", "partition", "predicate"),
        (),
        ("objects",),
        {"predicate": ("objects", "partition")},
        uses_partition=True,
    ),
    "place": SamplerKind(
        _place,
        ("objects", "at", "predicate"),
        ("distinct", "unlike"),
        ("objects", "at"),
        {"predicate": ("objects", "at")},
    ),
    "each": SamplerKind(_each, ("objects", "predicate"), (), ("objects",), {"predicate": ("objects",)}),
}
"""Every structural sampler by the name a DPGC ``structures`` entry gives in ``sampler``."""
