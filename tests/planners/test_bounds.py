"""Work bounded by the request: grounding, h_FF and shortening stop at the deadline or the stop event,
a problem too large to ground is refused before it is grounded, and the grounding cache is bounded in bytes.

A 1,000-block blocksworld problem (33 KB of PDDL, 2,002,000 ground actions) is the case in point: once,
building its prompt ground every action, minutes past the request's time limit, and kept gigabytes.
"""

from __future__ import annotations

import random
import subprocess
import sys
import threading
import time
import tracemalloc

import pytest

from gideon_cd import plan
from gideon_cd.errors import LimitError, TimeLimitReached, WorkCancelled, WorkStopped
from gideon_cd.lm.batch import plan_many
from gideon_cd.pddl import domain_graph, matching
from gideon_cd.pddl import task as task_module
from gideon_cd.pddl.budget import DEFAULT_MAX_GROUNDING, UNLIMITED, Budget
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.matching import canonical_task, domain_from_text, match_domain
from gideon_cd.pddl.plan_text import read_plan
from gideon_cd.pddl.shorten import shortened_steps
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.sized_cache import SizedCache
from gideon_cd.pddl.task import Task, load_task, parse_task
from gideon_cd.pddl.validate import replay
from gideon_cd.planners import grounding
from gideon_cd.planners.grounding import GROUNDING_CACHE_BYTES, Grounding, grounding_bound, grounding_for
from gideon_cd.planners.relaxed import RelaxedTask
from gideon_cd.resources import domain_path

HANG_S = 20.0  # a generous bound that only work ignoring its budget passes (the unbounded run took minutes)


def blocks_problem(n: int) -> Task:
    """``n`` blocks in towers of ten, to be stacked in reverse order: the 1,000-block case of issue #36."""
    names = [f"b{i}" for i in range(n)]
    towers = [names[i : i + 10] for i in range(0, n, 10)]
    init = ["(handempty)"]
    for tower in towers:
        init += [f"(ontable {tower[0]})", f"(clear {tower[-1]})"]
        init += [f"(on {above} {below})" for below, above in zip(tower, tower[1:])]
    goal = [f"(on {below} {above})" for tower in towers for below, above in zip(tower, tower[1:])]
    problem = (
        f"(define (problem blocks-{n}) (:domain blocksworld) (:objects {' '.join(names)})\n"
        f"(:init {' '.join(init)})\n(:goal (and {' '.join(goal)})))\n"
    )
    return parse_task(domain_path("blocksworld").read_text(), problem, problem_file=f"blocks-{n}.pddl")


@pytest.fixture(scope="module")
def thousand_blocks() -> Task:
    return blocks_problem(1000)


def examples(domain: str) -> list[Task]:
    problems = sorted(domain_path(domain).parent.glob("examples/*.pddl"))
    return [load_task(domain_path(domain), p) for p in problems]


def test_a_problem_too_large_to_ground_is_refused_at_once_naming_the_limit(thousand_blocks) -> None:
    start = time.monotonic()
    with pytest.raises(LimitError) as info:
        grounding_for(Simulator(thousand_blocks))
    assert time.monotonic() - start < 2.0  # counted from types and static facts, nothing grounded
    message = str(info.value)
    assert message.startswith("blocks-1000.pddl: the problem could ground to more than 1,000,000 actions")
    assert "max_grounding" in message and "--max-grounding" in message
    assert not isinstance(info.value, WorkStopped)  # a user error (exit 2, HTTP 400), not a timeout


def test_the_bound_counts_every_action_and_static_facts_keep_it_tight() -> None:
    """The bound is never below the grounding (it is an upper bound), and equals it where the grounding
    starts from every type-correct atom (the small problems of the bundled domains)."""
    for domain in ("blocksworld", "gripper", "logistics", "ferry", "miconic", "spanner", "joint_bar"):
        for task in examples(domain):
            sim = Simulator(task, budget=UNLIMITED)
            grounded = len(Grounding(sim, "needed", grounding._seed_atoms(task)[0]).actions)
            bound = grounding_bound(sim)
            assert grounded <= bound, (domain, grounded, bound)
            assert bound <= 1.2 * grounded + 10, (domain, grounded, bound)  # static facts prune, as grounding does
    assert grounding_bound(Simulator(blocks_problem(100))) == 2 * 100 + 2 * 100 * 100


def naive_bound(sim: Simulator) -> int:
    """The bound's definition where grounding starts from every type-correct atom (the examples' sizes), counted by
    one query over every static atom of each schema (their cross product)."""
    from gideon_cd.pddl.logic import And, Atom, conjuncts
    from gideon_cd.pddl.query import Query
    from gideon_cd.pddl.state import State
    from gideon_cd.planners.grounding import relax

    task = sim.task
    facts = State(a for a in task.init if a[0] in task.static_predicates)
    total = 0
    for schema in task.actions:
        parts = conjuncts(relax(schema.precondition))
        atoms = [p for p in parts if isinstance(p, Atom) and p.predicate in task.static_predicates]
        bound = {v for a in atoms for v in a.variables()}
        joined = tuple((n, t) for n, t in schema.parameters if n in bound)
        count = sum(1 for _ in Query(sim, joined, And(tuple(atoms))).solutions(facts, {})) if atoms else 1
        for name, typ in schema.parameters:
            if name not in bound:
                count *= len(task.objects_of(typ))
        total += count
    return total


def test_the_bound_counts_groups_of_static_atoms_apart_as_their_cross_product_would() -> None:
    """Static atoms that share no variable are counted apart and multiplied: the same bound as one join over all,
    and a cap below it still stops the count above the cap."""
    for domain in ("blocksworld", "gripper", "logistics", "ferry", "miconic", "spanner", "joint_bar"):
        for task in examples(domain):
            sim = Simulator(task, budget=UNLIMITED)
            exact = naive_bound(sim)
            assert grounding_bound(sim) == exact, domain
            assert grounding_bound(sim, cap=exact // 2) > exact // 2, domain


def spanner_problem(locations: int, spanners: int, nuts: int) -> Task:
    """A bundled-spanner problem: a corridor of ``locations``, the spanners along it, the nuts at its end."""
    places = [f"l{i}" for i in range(1, locations + 1)]
    objects = " ".join(places) + " - location bob - man " + " ".join(f"s{i}" for i in range(1, spanners + 1))
    objects += " - spanner " + " ".join(f"n{i}" for i in range(1, nuts + 1)) + " - nut"
    init = [f"(link {a} {b})" for a, b in zip(places, places[1:], strict=False)] + [f"(at bob {places[0]})"]
    init += [f"(at s{i} {places[i % locations]}) (useable s{i})" for i in range(1, spanners + 1)]
    init += [f"(at n{i} {places[-1]}) (loose n{i})" for i in range(1, nuts + 1)]
    goal = " ".join(f"(tightened n{i})" for i in range(1, nuts + 1))
    text = f"(define (problem corridor) (:domain spanner) (:objects {objects}) (:init {' '.join(init)}) "
    return parse_task(domain_path("spanner").read_text(), text + f"(:goal (and {goal})))")


def test_atoms_no_effect_can_change_bind_the_bound_where_grounding_starts_from_the_initial_state() -> None:
    """20x spanner: a nut's ``at`` never changes (only men and spanners move), so the bound counts a tightening
    at the nuts' one place, not at every location (1.2M actions, refused), and stays above the grounding."""
    task = spanner_problem(120, 100, 100)
    assert grounding.grounds_from_init(task)
    sim = Simulator(task, budget=UNLIMITED)
    grounded = len(Grounding(sim, "needed", grounding._seed_atoms(task)[0]).actions)
    bound = grounding_bound(sim)
    assert grounded <= bound <= 3 * grounded and bound < DEFAULT_MAX_GROUNDING // 10  # pick-ups: anywhere
    assert naive_bound(sim) > DEFAULT_MAX_GROUNDING  # the static atoms alone: refused
    small = spanner_problem(6, 5, 5)  # grounded from every type-correct atom: a nut may be anywhere
    assert not grounding.grounds_from_init(small)
    grounded = len(Grounding(Simulator(small), "needed", grounding._seed_atoms(small)[0]).actions)
    assert grounded <= grounding_bound(Simulator(small)) and grounded > 5 * 5 * 6  # tightenings at every place


def test_conditional_effects_count_towards_the_limit_while_grounding() -> None:
    """The bound counts actions; a ``forall`` effect multiplies what each holds, so the grounder counts those too."""
    task = examples("joint_bar")[0]
    actions = grounding_bound(Simulator(task, budget=UNLIMITED))
    with pytest.raises(LimitError, match="actions and conditional effects.*--max-grounding"):
        Grounding(Simulator(task, budget=Budget(max_grounding=actions)), "all", grounding._seed_atoms(task)[0])
    assert Grounding(Simulator(task, budget=UNLIMITED), "all", grounding._seed_atoms(task)[0]).ops


def test_a_raised_limit_grounds_until_the_deadline(thousand_blocks) -> None:
    start = time.monotonic()
    budget = Budget.starting(start, time_limit=1.0, max_grounding=3_000_000)
    with pytest.raises(TimeLimitReached, match="time limit ran out while grounding") as info:
        RelaxedTask(Simulator(thousand_blocks, budget=budget))
    assert info.value.status == "timeout"
    assert time.monotonic() - start < HANG_S


def test_grounding_stops_when_the_request_is_cancelled(thousand_blocks) -> None:
    stop = threading.Event()
    timer = threading.Timer(0.5, stop.set)
    timer.start()
    start = time.monotonic()
    try:
        with pytest.raises(WorkCancelled, match="cancelled while grounding") as info:
            grounding_for(Simulator(thousand_blocks, budget=Budget(stop_event=stop, max_grounding=None)))
    finally:
        timer.cancel()
    assert info.value.status == "cancelled"
    assert time.monotonic() - start < HANG_S


def test_canonical_naming_stops_at_the_deadline(thousand_blocks) -> None:
    """Naming the objects of 1,000 blocks in towers of ten refines colours for 1.4 s (2,000: 6.3 s; one tie broken
    a tower); under a budget it stops."""
    match = match_domain(thousand_blocks)
    start = time.monotonic()
    with pytest.raises(TimeLimitReached, match="while naming the problem's objects") as info:
        canonical_task(thousand_blocks, match, Budget.starting(start, time_limit=0.3, max_grounding=None))
    assert info.value.status == "timeout"
    assert time.monotonic() - start < HANG_S


def test_canonical_naming_stops_when_the_request_is_cancelled_from_another_thread(thousand_blocks) -> None:
    match = match_domain(thousand_blocks)
    stop = threading.Event()
    timer = threading.Timer(0.3, stop.set)
    timer.start()
    start = time.monotonic()
    try:
        with pytest.raises(WorkCancelled, match="cancelled while naming the problem's objects") as info:
            canonical_task(thousand_blocks, match, Budget(stop_event=stop, max_grounding=None))
    finally:
        timer.cancel()
    assert info.value.status == "cancelled"
    assert time.monotonic() - start < HANG_S


def test_h_ff_evaluation_stops_when_the_request_is_cancelled() -> None:
    """A grounding already made (and cached) costs nothing; evaluating h_FF on it still honours the budget."""
    task = blocks_problem(40)
    relaxed_task = RelaxedTask(Simulator(task))
    assert relaxed_task.evaluate(Simulator(task).initial_state)[0] > 0
    stop = threading.Event()
    stopped = RelaxedTask(Simulator(task, budget=Budget(stop_event=stop)))
    stop.set()
    with pytest.raises(WorkCancelled, match="while computing h_FF"):
        stopped.evaluate(Simulator(task).initial_state)


def test_shortening_out_of_time_returns_the_valid_plan_it_has() -> None:
    problem = sorted(domain_path("blocksworld").parent.glob("examples/*.pddl"))[0]
    task = load_task(domain_path("blocksworld"), problem)
    plan = read_plan(problem.with_suffix(".plan")).actions
    sim = Simulator(task)
    state = sim.initial_state
    pick = next(a for a in sim.applicable(state) if a.name in ("pick-up", "unstack"))
    back = next(a for a in sim.applicable(sim.apply(state, pick)) if sim.apply(sim.apply(state, pick), a) == state)
    detour: list[GroundAction] = [pick, back, *plan]
    assert [a for a, _ in shortened_steps(sim, detour)] == plan
    spent = Simulator(task, budget=Budget(deadline=time.monotonic()))
    kept = [a for a, _ in shortened_steps(spent, detour)]
    assert kept == detour and replay(spent, kept).valid
    cancelled = threading.Event()
    cancelled.set()
    assert [a for a, _ in shortened_steps(Simulator(task, budget=Budget(stop_event=cancelled)), detour)] == detour


def test_the_sized_cache_evicts_by_bytes_least_recently_used_first() -> None:
    cache: SizedCache[str, str] = SizedCache(max_bytes=100)
    assert cache.put("a", "A", 40) and cache.put("b", "B", 40)
    assert cache.get("a") == "A"  # now the most recently used
    assert cache.put("c", "C", 40)  # 120 bytes: "b" goes
    assert cache.get("b") is None and cache.get("a") == "A" and cache.get("c") == "C"
    assert cache.bytes == 80 and len(cache) == 2
    assert not cache.put("huge", "H", 101)  # larger than the whole budget: never kept
    assert cache.get("huge") is None and cache.bytes == 80
    assert cache.put("a", "A2", 10) and cache.bytes == 50 and cache.get("a") == "A2"


def test_get_or_make_makes_a_missing_value_once_and_keeps_it_by_its_size() -> None:
    cache: SizedCache[str, list[int]] = SizedCache(max_bytes=100)
    made: list[str] = []

    def make(key: str, size: int) -> list[int]:
        return cache.get_or_make(key, lambda: made.append(key) or [size], lambda value: value[0])

    assert make("a", 60) == [60] and make("a", 60) == [60] and made == ["a"]
    assert make("b", 60) == [60] and cache.get("a") is None  # 120 bytes: "a" went
    assert make("huge", 500) == [500] and cache.get("huge") is None and cache.get("b") == [60]


def test_domain_caches_are_bounded_in_bytes() -> None:
    """Parsed domains, domain graphs and matching candidates: many distinct large domains (a hostile client's)
    never keep more than each cache's byte budget (here 1 MiB each, with 20 KB domains: 16-32 bytes a character)."""
    caches = (task_module._DOMAIN_CACHE, domain_graph._GRAPHS, matching._CANDIDATES)
    defaults = [cache.max_bytes for cache in caches]
    base = domain_path("blocksworld").read_text()
    padding = "; " + "x" * 20_000 + "\n"  # a comment: the same domain, a distinct (large) text
    problem = sorted(domain_path("blocksworld").parent.glob("examples/*.pddl"))[0].read_text()
    try:
        for cache in caches:
            cache.max_bytes = 1024 * 1024
            cache.clear()
        for i in range(8):
            text = f"{padding}; {i}\n{base}"
            assert match_domain(parse_task(text, problem), {"mine": domain_from_text(text)}) is not None
            for cache in caches:
                assert cache.bytes <= cache.max_bytes
        assert all(len(cache) < 8 for cache in caches)  # the oldest went
    finally:
        for cache, default in zip(caches, defaults, strict=True):
            cache.max_bytes = default
            cache.clear()


def test_a_groundings_estimated_bytes_are_near_what_it_holds() -> None:
    """The cache's budget is only as good as the estimate: within 2x of what tracemalloc sees it keep."""
    for task in (blocks_problem(30), examples("logistics")[-1], examples("joint_bar")[0]):
        sim = Simulator(task, budget=UNLIMITED)
        seed = grounding._seed_atoms(task)[0]
        tracemalloc.start()
        try:
            built = Grounding(sim, "needed", seed)
            held = tracemalloc.get_traced_memory()[0]
        finally:
            tracemalloc.stop()
        assert held / 2 <= built.estimated_bytes() <= held * 2, (task.problem_name, held)


def test_the_grounding_cache_stays_within_its_byte_budget() -> None:
    """Groundings of ever larger problems under a 4 MiB budget: the cache's estimated bytes never pass it, the
    least recently used goes first, and one larger than the whole budget is used but not kept."""
    assert GROUNDING_CACHE_BYTES <= 256 * 1024 * 1024
    default = grounding._CACHE.max_bytes
    try:
        grounding._CACHE.max_bytes = 4 * 1024 * 1024
        grounding._CACHE.clear()
        sizes = {}
        for n in (20, 30, 40, 50):  # about 0.5, 1, 1.8 and 2.9 MB
            sizes[n] = grounding_for(Simulator(blocks_problem(n)))
            assert grounding._CACHE.bytes <= grounding._CACHE.max_bytes
        assert grounding_for(Simulator(blocks_problem(50))) is sizes[50]  # kept
        assert grounding_for(Simulator(blocks_problem(20))) is not sizes[20]  # evicted, so made again
        grounding._CACHE.max_bytes = 1024  # a budget no grounding fits
        grounding._CACHE.clear()
        task = blocks_problem(30)
        first = grounding_for(Simulator(task))
        assert len(grounding._CACHE) == 0 and grounding_for(Simulator(task)) is not first
    finally:
        grounding._CACHE.max_bytes = default
        grounding._CACHE.clear()


def test_the_default_limit_leaves_every_bundled_and_training_size_problem_alone() -> None:
    for domain in ("blocksworld", "gripper", "logistics", "ferry", "miconic", "spanner", "joint_bar", "joint_bar_25"):
        for task in examples(domain):
            assert grounding_bound(Simulator(task)) < DEFAULT_MAX_GROUNDING / 100
    assert grounding_bound(Simulator(blocks_problem(700))) < DEFAULT_MAX_GROUNDING


@pytest.fixture(scope="module")
def thousand_blocks_file(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("bounds") / "blocks-1000.pddl"
    path.write_text(blocks_problem(1000).problem_text)
    return str(path)


@pytest.mark.slow
def test_plan_refuses_a_1000_block_problem_at_once(thousand_blocks_file) -> None:
    """The default: refused before grounding, an error naming the user's file and the flag (exit 2, HTTP 400)."""
    start = time.monotonic()
    with pytest.raises(LimitError, match="blocks-1000.pddl: .*more than 1,000,000 actions.*--max-grounding"):
        plan(domain_path("blocksworld"), thousand_blocks_file, time_limit=5)
    assert time.monotonic() - start < HANG_S


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["state", "search"])
def test_plan_with_a_raised_limit_times_out_at_its_time_limit(thousand_blocks_file, mode) -> None:
    """Grounding under the plan's budget: ``timeout``, not minutes of grounding past the limit."""
    start = time.monotonic()
    result = plan(domain_path("blocksworld"), thousand_blocks_file, mode=mode, time_limit=2.5, max_grounding=5_000_000)
    assert str(result.status) == "timeout" and not result.actions  # naming takes 1.4 s: grounding ran out
    assert time.monotonic() - start < HANG_S + 2.5


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["state", "search"])
def test_plan_out_of_time_while_naming_objects_returns_a_timeout_result(thousand_blocks_file, mode) -> None:
    """The default model is trained on canonical names: recognising the problem names its 1,000 objects
    (1.4 s unbounded, 6.3 s for 2,000), under the plan's budget, so ``time_limit=1`` ends as ``timeout``, not an
    error."""
    start = time.monotonic()
    result = plan(domain_path("blocksworld"), thousand_blocks_file, mode=mode, time_limit=1, max_grounding=5_000_000)
    assert str(result.status) == "timeout" and not result.actions and not result.report.valid
    assert time.monotonic() - start < 10.0  # only a hang fails this


@pytest.mark.slow
def test_plan_of_1000_blocks_named_at_once_times_out_while_grounding(tmp_path) -> None:
    """Random towers have few ties, so naming their objects takes well under a second: here the plan's time runs
    out in the grounding of its first prompt, under the same budget."""
    rng = random.Random(0)
    order = rng.sample([f"b{i}" for i in range(1000)], 1000)
    cuts = [0, *sorted(rng.sample(range(1, 1000), 99)), 1000]
    towers = [order[a:b] for a, b in zip(cuts, cuts[1:])]
    init = ["(handempty)"]
    for tower in towers:
        init += [f"(ontable {tower[0]})", f"(clear {tower[-1]})"]
        init += [f"(on {above} {below})" for below, above in zip(tower, tower[1:])]
    goal = [f"(on {b} {a})" for a, b in zip(order, order[1:])]  # one tower of all the blocks
    problem = tmp_path / "random-towers.pddl"
    problem.write_text(
        f"(define (problem random-towers) (:domain blocksworld) (:objects {' '.join(order)})\n"
        f"(:init {' '.join(init)})\n(:goal (and {' '.join(goal)})))\n"
    )
    task = load_task(domain_path("blocksworld"), problem)
    start = time.monotonic()
    canonical_task(task, match_domain(task), Budget.starting(start, time_limit=1.0, max_grounding=None))  # in time
    start = time.monotonic()
    result = plan(domain_path("blocksworld"), problem, time_limit=1, max_grounding=5_000_000)
    assert str(result.status) == "timeout" and not result.actions
    assert time.monotonic() - start < 10.0  # grounding all of it unbounded takes minutes


@pytest.mark.slow
@pytest.mark.parametrize("batch_size", [1, 4])
def test_plan_many_out_of_time_while_naming_objects_times_out_that_problem(thousand_blocks_file, batch_size) -> None:
    """One by one and in batched rows alike: the large problem's result is ``timeout``, the small one beside
    it is still solved."""
    blocks = domain_path("blocksworld")
    small = sorted(blocks.parent.glob("examples/*.pddl"))[0]
    start = time.monotonic()
    problems = [(blocks, thousand_blocks_file), (blocks, small)]
    results = plan_many(problems, batch_size=batch_size, workers=1, time_limit=1, max_grounding=5_000_000)
    assert [str(r.status) for r in results] == ["timeout", "solved"]
    assert not results[0].actions
    assert time.monotonic() - start < 10.0


@pytest.mark.slow
def test_plan_cancelled_from_another_thread_while_naming_objects_ends_as_cancelled(thousand_blocks_file) -> None:
    stop = threading.Event()
    timer = threading.Timer(0.3, stop.set)
    timer.start()
    start = time.monotonic()
    try:
        result = plan(domain_path("blocksworld"), thousand_blocks_file, stop_event=stop, max_grounding=5_000_000)
    finally:
        timer.cancel()
    assert str(result.status) == "cancelled" and not result.actions
    assert time.monotonic() - start < 10.0


@pytest.mark.slow
def test_plan_cancelled_while_grounding_ends_as_cancelled(thousand_blocks_file) -> None:
    stop = threading.Event()
    timer = threading.Timer(1.0, stop.set)
    timer.start()
    try:
        result = plan(domain_path("blocksworld"), thousand_blocks_file, stop_event=stop, max_grounding=None)
    finally:
        timer.cancel()
    assert str(result.status) == "cancelled"


@pytest.mark.slow
def test_the_cli_refuses_a_1000_block_problem_with_exit_2(thousand_blocks_file) -> None:
    start = time.monotonic()
    result = subprocess.run(
        [sys.executable, "-m", "gideon_cd.cli", "plan", "blocksworld", thousand_blocks_file, "--time-limit", "5"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2, result
    assert result.stderr.startswith(f"error: {thousand_blocks_file}: the problem could ground to more than")
    assert "--max-grounding" in result.stderr and "Traceback" not in result.stderr
    assert time.monotonic() - start < HANG_S
