"""Structural samplers: each draws what its docstring promises, for every size, deterministically."""

from __future__ import annotations

import collections
import math
import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gideon_cd.data.samplers import SAMPLERS, SamplerRefusal, Structure, StructureDraw, random_forest, weighted_index


def run(sampler: str, pools: dict[str, tuple[str, ...]], seed: int = 0, draw: StructureDraw | None = None, **params):
    """Run one ``sampler`` with ``params`` over ``pools`` (or into an existing ``draw``)."""
    draw = draw or StructureDraw(dict(pools))
    facts = draw.run(Structure(sampler, sampler, params, f"structures.{sampler}"), random.Random(seed))
    return facts, draw


def names(prefix: str, n: int) -> tuple[str, ...]:
    return tuple(f"{prefix}{i}" for i in range(1, n + 1))


def test_random_forest_is_uniform_over_all_forests_of_three_blocks() -> None:
    # 3 labelled blocks form 13 forests (1 of three towers, 6 of one tower, 6 of a pair and a single)
    rng = random.Random(7)
    counts = collections.Counter(frozenset(map(tuple, random_forest("abc", rng))) for _ in range(13_000))
    assert len(counts) == 13
    assert max(counts.values()) < 1.15 * 1000 and min(counts.values()) > 0.85 * 1000


def _forest_with_choices(items, rng: random.Random) -> list[list[str]]:
    """The forest sampler as it was before 2026-12-24 (``rng.choices`` over the Lah numbers), the reference
    for draws whose weights fit a float."""
    n = len(items)
    weights = [math.comb(n - 1, k - 1) * math.factorial(n) // math.factorial(k) for k in range(1, n + 1)]
    k = rng.choices(range(1, n + 1), weights=weights)[0]
    order = list(items)
    rng.shuffle(order)
    cuts = sorted(rng.sample(range(1, n), k - 1))
    bounds = [0, *cuts, n]
    return [order[a:b] for a, b in zip(bounds, bounds[1:])]


@pytest.mark.parametrize("n", [1, 2, 3, 10, 50, 120, 166])
def test_random_forest_draws_what_it_drew_before_where_the_weights_fit_a_float(n: int) -> None:
    blocks = names("b", n)
    for seed in range(20):
        assert random_forest(blocks, random.Random(seed)) == _forest_with_choices(blocks, random.Random(seed))


@pytest.mark.parametrize("n", [167, 300])
def test_random_forest_draws_past_a_floats_range(n: int) -> None:
    # rng.choices raised OverflowError here (the sum of the Lah numbers passes a float from 167 blocks on)
    blocks = names("b", n)
    with pytest.raises(OverflowError):
        _forest_with_choices(blocks, random.Random(0))
    forest = random_forest(blocks, random.Random(0))
    assert sorted(b for tower in forest for b in tower) == sorted(blocks)
    assert forest == random_forest(blocks, random.Random(0))
    facts, _ = run("towers", {"blocks": blocks}, 1, objects="blocks", on="on", base="ontable", top="clear")
    assert sum(1 for f in facts if f[0] == "ontable") == sum(1 for f in facts if f[0] == "clear")


def test_weighted_index_of_integers_past_a_float_keeps_the_proportions() -> None:
    huge = 2**2000  # float(huge) overflows
    rng = random.Random(5)
    counts = collections.Counter(weighted_index([huge, 0, 3 * huge], rng) for _ in range(8_000))
    assert counts[1] == 0
    assert 0.22 < counts[0] / 8_000 < 0.28
    with pytest.raises(ValueError):
        weighted_index([0, 0], rng)


@given(st.integers(0, 12), st.integers(0, 2**32))
def test_towers_are_a_forest_with_consistent_bases_and_tops(n: int, seed: int) -> None:
    blocks = names("b", n)
    facts, _ = run("towers", {"blocks": blocks}, seed, objects="blocks", on="on", base="ontable", top="clear")
    on = {(f[1], f[2]) for f in facts if f[0] == "on"}
    bases = {f[1] for f in facts if f[0] == "ontable"}
    tops = {f[1] for f in facts if f[0] == "clear"}
    below = dict(on)
    assert len(below) == len(on), "a block stands on one block"
    assert len({lower for _, lower in on}) == len(on), "a block carries one block"
    assert bases == set(blocks) - set(below) and tops == set(blocks) - {lower for _, lower in on}
    for block in blocks:  # every tower reaches the table: no cycles
        seen = set()
        while block in below:
            assert block not in seen
            seen.add(block)
            block = below[block]
        assert block in bases


def test_chain_and_order_follow_pool_order_across_pools() -> None:
    objects = {"start": ("shed",), "middle": names("l", 2), "end": ("gate",)}
    chain, _ = run("chain", objects, objects=["start", "middle", "end"], predicate="link")
    assert chain == (("link", "shed", "l1"), ("link", "l1", "l2"), ("link", "l2", "gate"))
    order, _ = run("order", {"floors": names("f", 3)}, objects="floors", predicate="above")
    assert order == (("above", "f1", "f2"), ("above", "f1", "f3"), ("above", "f2", "f3"))


@given(st.integers(1, 5), st.integers(0, 10), st.integers(0, 2**32))
def test_partition_covers_every_item_once_and_fills_every_group(groups: int, extra: int, seed: int) -> None:
    objects = {"cities": names("c", groups), "locs": names("l", groups + extra)}
    facts, draw = run("partition", objects, seed, items="locs", groups="cities", predicate="in-city")
    assert sorted(f[1] for f in facts) == sorted(objects["locs"])
    assert {f[2] for f in facts} == set(objects["cities"])
    airports, draw = run("pick_per_group", {}, seed, draw=draw, partition="partition", pool="airports", predicate="ap")
    assert len(draw.objects["airports"]) == groups
    assert {("in-city", a, c) for (_, a), c in zip(airports, objects["cities"])} <= set(facts)
    trucks = {**draw.objects, "trucks": names("t", groups)}
    draw.objects.update(trucks)
    placed, _ = run("place_per_group", {}, seed, draw=draw, objects="trucks", partition="partition", predicate="at")
    city_of = {f[1]: f[2] for f in facts}
    assert [city_of[f[2]] for f in placed] == list(objects["cities"]), "truck k stands in city k"


def test_partition_with_more_groups_than_items_is_redrawn() -> None:
    with pytest.raises(SamplerRefusal):
        run("partition", {"cities": names("c", 3), "locs": names("l", 2)}, items="locs", groups="cities")


def test_place_distinct_and_unlike() -> None:
    objects = {"people": names("p", 3), "floors": names("f", 3)}
    for seed in range(50):
        origin, draw = run("place", objects, seed, objects="people", at="floors", predicate="origin", distinct=True)
        assert len({f[2] for f in origin}) == 3
        destination = draw.run(
            Structure(
                "dest", "place", {"objects": "people", "at": "floors", "predicate": "destin", "unlike": "place"}, ""
            ),
            random.Random(seed),
        )
        assert all(o[2] != d[2] for o, d in zip(origin, destination))
    with pytest.raises(SamplerRefusal):
        run("place", {"a": names("a", 2), "b": ("b1",)}, objects="a", at="b", predicate="p", distinct=True)


def test_each_and_the_catalogue() -> None:
    facts, _ = run("each", {"balls": names("ball", 2)}, objects="balls", predicate="ball")
    assert facts == (("ball", "ball1"), ("ball", "ball2"))
    assert set(SAMPLERS) == {
        "towers",
        "chain",
        "order",
        "partition",
        "pick_per_group",
        "place_per_group",
        "place",
        "each",
    }
    for kind in SAMPLERS.values():
        assert set(kind.pool_params) <= set(kind.required) | set(kind.optional)
        assert set(kind.arguments) <= set(kind.required) | set(kind.optional)
        assert all(set(a) <= set(kind.pool_params) | {"partition"} for a in kind.arguments.values())


def test_same_seed_same_draw() -> None:
    objects = {"blocks": names("b", 8)}
    a, _ = run("towers", objects, 3, objects="blocks", on="on")
    b, _ = run("towers", objects, 3, objects="blocks", on="on")
    assert a == b
