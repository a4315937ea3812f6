"""Search mode: greedy first, complete, exhaustive on small problems, its limits, counters and streaming."""

from __future__ import annotations

import functools
import json
import random
import threading
from collections import deque

import pytest
import torch

from gideon_cd.cli import main
from gideon_cd.decoding.modes import Mode, make_processors
from gideon_cd.errors import GideonError, TimeLimitReached
from gideon_cd.lm import search
from gideon_cd.lm.loading import load_model
from gideon_cd.lm.planning import PlannedStep, PlanResult, Status, stream_plan
from gideon_cd.lm.planning import plan as shortened_plan
from gideon_cd.lm.search import _Scorer, greedy_choice
from gideon_cd.pddl.plan_text import format_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import Task, load_task, parse_task
from gideon_cd.pddl.validate import replay
from gideon_cd.resources import domain_path, domains_dir
from tests.helpers.tiny_models import build_model, near_goal_states, tiny

JOINT_BAR = domain_path("joint_bar")
JOINT_BAR_1 = domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl"

# A road map: ``go`` follows one-way roads, ``finish`` needs a loop road at the current spot.
ROADS_DOMAIN = """(define (domain oneway) (:requirements :strips :typing) (:types spot)
  (:predicates (at ?s - spot) (road ?a ?b - spot) (done))
  (:action go :parameters (?a ?b - spot) :precondition (and (at ?a) (road ?a ?b))
    :effect (and (not (at ?a)) (at ?b)))
  (:action finish :parameters (?s - spot) :precondition (and (at ?s) (road ?s ?s)) :effect (done)))"""

# These tests compare the plans search itself finds (greedy dives, anytime improvements), so as written:
# plan() would shorten them after the search.
plan = functools.partial(shortened_plan, shorten=False)


def roads(spots: int, pairs: list[tuple[int, int]]) -> str:
    """A problem of :data:`ROADS_DOMAIN`: spots s0..s{n-1}, start at s0, the given roads, goal (done)."""
    objects = " ".join(f"s{i}" for i in range(spots))
    init = " ".join(f"(road s{a} s{b})" for a, b in pairs)
    return f"(define (problem p) (:domain oneway) (:objects {objects} - spot) (:init (at s0) {init}) (:goal (done)))"


# Every spot but the last has dead-end side roads; only the chain s0 -> s1 -> ... -> s5 reaches the loop.
MAZE = roads(22, [(i, i + 1) for i in range(5)] + [(i, 6 + 3 * i + k) for i in range(5) for k in range(3)] + [(5, 5)])
UNSOLVABLE = roads(4, [(0, 1), (1, 0), (0, 2), (2, 3), (3, 2)])  # no loop road: (done) never holds
SMALL = [
    roads(3, [(0, 1), (1, 0), (0, 2), (2, 2)]),
    roads(5, [(0, 1), (1, 2), (2, 3), (3, 4), (4, 4), (0, 3), (2, 0)]),
    roads(6, [(0, 1), (1, 0), (1, 2), (2, 1), (2, 3), (3, 4), (4, 5), (5, 5), (3, 0)]),
    UNSOLVABLE,
    roads(2, [(0, 0)]),  # one step: finish at once
]

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def whole_plan():
    """A random tiny model of the ``compact`` format (whole plan in one answer)."""
    return tiny("byte_bpe")


@pytest.fixture(scope="module")
def stepwise():
    """A random tiny model of the ``step`` format (one action per prompt)."""
    tokenizer = tiny("byte_bpe")[1]
    return build_model(tokenizer, seed=1, prompt_format="step"), tokenizer


@pytest.fixture(scope="module")
def bundled():
    return load_model(None)


def shortest_plan_length(task: Task) -> int | None:
    """Breadth-first search over the simulator: the length of a shortest plan, or None when there is none."""
    sim = Simulator(task)
    depth = {sim.initial_state: 0}
    frontier = deque([sim.initial_state])
    while frontier:
        state = frontier.popleft()
        if sim.goal_reached(state):
            return depth[state]
        for _, child in sim.successors(state):
            if child not in depth:
                depth[child] = depth[state] + 1
                frontier.append(child)
    return None


def check_result(task: Task, result: PlanResult) -> None:
    """What every search result satisfies: a solved plan validates on its own, counters add up."""
    report = replay(Simulator(task), result.actions)
    assert report.valid == (result.status == Status.SOLVED) == result.report.valid
    assert result.actions == [] or result.status == Status.SOLVED  # nothing unsafe is handed out
    stats = result.search
    assert stats is not None and result.mode == Mode.SEARCH
    assert stats.model_calls <= stats.nodes_expanded <= stats.max_nodes
    assert stats.nodes_generated >= stats.model_calls
    assert len(result.actions) <= stats.nodes_expanded
    assert 0 <= stats.model_s + stats.simulator_s <= result.total_time_s
    assert result.to_dict()["search"] == stats.to_dict()


def test_search_follows_the_greedy_path_when_greedy_succeeds(bundled):
    greedy = plan(JOINT_BAR, JOINT_BAR_1, bundled, "state")
    searched = plan(JOINT_BAR, JOINT_BAR_1, bundled, "search")
    assert greedy.status == searched.status == Status.SOLVED
    assert searched.actions == greedy.actions
    stats = searched.search
    assert stats.nodes_expanded == stats.model_calls == len(searched.actions)  # no backtracking, one pass a node
    check_result(load_task(JOINT_BAR, JOINT_BAR_1), searched)


def test_replanning_searches_from_the_given_state(bundled):
    plan_text = JOINT_BAR_1.with_suffix(".plan").read_text()
    task, state, rest = near_goal_states(JOINT_BAR, JOINT_BAR_1, plan_text, steps_left=3)
    result = plan(JOINT_BAR, JOINT_BAR_1, bundled, "search", initial_state=sorted(state))
    assert result.status == Status.SOLVED and result.from_state == "given"
    assert replay(Simulator(task), result.actions, state).valid


@pytest.mark.parametrize("name", ["problem_00002", "problem_00003"])
def test_search_solves_spanner_where_greedy_walks_past_the_spanners(whole_plan, name):
    """Spanner's links are one way: greedy state mode with a model that never saw spanner ends in a dead end."""
    domain, problem = domain_path("spanner"), domains_dir() / "spanner" / "examples" / f"{name}.pddl"
    assert plan(domain, problem, whole_plan, "state", any_domain=True, fallback=None).status == Status.DEAD_END
    default = plan(domain, problem, whole_plan, "state", any_domain=True)  # the fallback searches from the start
    assert default.status == Status.SOLVED and default.found_by == "search"
    assert replay(Simulator(load_task(domain, problem)), default.actions).valid
    result = plan(domain, problem, whole_plan, "search", any_domain=True)
    assert result.status == Status.SOLVED
    check_result(load_task(domain, problem), result)


@pytest.mark.parametrize("family", ["whole_plan", "stepwise"])
def test_search_solves_a_maze_greedy_state_mode_fails(family, request):
    model = request.getfixturevalue(family)
    task = parse_task(ROADS_DOMAIN, MAZE)
    greedy = plan(task, None, model, "state", max_steps=30, fallback=None)
    assert greedy.status != Status.SOLVED  # the random model alone walks into a dead end
    searched = plan(task, None, model, "search", max_steps=30)
    assert searched.status == Status.SOLVED and len(searched.actions) == 6
    assert searched.search.nodes_expanded > 6  # it backtracked
    check_result(task, searched)


@pytest.mark.parametrize("family", ["whole_plan", "stepwise"])
@pytest.mark.parametrize("problem", SMALL, ids=[f"roads{i}" for i in range(len(SMALL))])
def test_search_solves_exactly_what_breadth_first_search_solves(family, problem, request):
    model = request.getfixturevalue(family)
    task = parse_task(ROADS_DOMAIN, problem)
    shortest = shortest_plan_length(task)
    result = plan(task, None, model, "search", max_steps=20)
    check_result(task, result)
    if shortest is None:
        assert result.status == Status.UNSOLVABLE and not result.search.depth_limited
        return
    assert result.status == Status.SOLVED and len(result.actions) >= shortest
    # within a bound of exactly the shortest length a plan is still found (states are re-expanded
    # when reached by a shorter path), and one below it the bounded space is exhausted
    bounded = plan(task, None, model, "search", max_steps=shortest)
    assert bounded.status == Status.SOLVED and len(bounded.actions) == shortest
    check_result(task, bounded)
    if shortest > 0:
        below = plan(task, None, model, "search", max_steps=shortest - 1)
        assert below.status == Status.UNSOLVABLE and below.search.depth_limited
        check_result(task, below)


def test_search_agrees_with_breadth_first_search_on_random_road_maps(whole_plan):
    rng = random.Random(5)
    outcomes = set()
    for _ in range(25):
        spots = rng.randint(2, 7)
        pairs = {(rng.randrange(spots), rng.randrange(spots)) for _ in range(rng.randint(1, 2 * spots))}
        pairs = {(a, b) for a, b in pairs if a != b} | ({(spots - 1,) * 2} if rng.random() < 0.7 else set())
        task = parse_task(ROADS_DOMAIN, roads(spots, sorted(pairs)))
        shortest = shortest_plan_length(task)
        for bound in (2, 10):
            result = plan(task, None, whole_plan, "search", max_steps=bound)
            check_result(task, result)
            expected = Status.SOLVED if shortest is not None and shortest <= bound else Status.UNSOLVABLE
            assert result.status == expected, (pairs, bound)
            outcomes.add((expected, result.search.depth_limited))
    assert len(outcomes) >= 3  # solved, unsolvable outright and unsolvable within the bound all occurred


@pytest.mark.parametrize("family", ["whole_plan", "stepwise"])
def test_a_state_reached_again_by_a_shorter_path_is_expanded_again(family, request):
    """With a tight max_steps, a state first expanded deep on a dive must be expanded again when reached shallower.

    s0 reaches s2 directly or through s1; the loop road is at s3 after s2. The two problems
    swap the names s1 and s2, and neither road appears in the prompt, so the model prefers the
    same first line in both: in one of them its dive takes the long way, closing s2 at depth 2.
    """
    model = request.getfixturevalue(family)
    expanded = []
    for a, b in ((1, 2), (2, 1)):
        task = parse_task(ROADS_DOMAIN, roads(4, [(0, a), (a, b), (0, b), (b, 3), (3, 3)]))
        result = plan(task, None, model, "search", max_steps=3)
        assert result.status == Status.SOLVED and len(result.actions) == 3
        check_result(task, result)
        expanded.append(result.search.nodes_expanded)
    assert sorted(expanded) == [3, 5]  # the long dive: s0 s1 s2 (s3 at the bound), then s2 again and s3


def test_node_limit_timeout_and_cancel(whole_plan):
    task = parse_task(ROADS_DOMAIN, MAZE)
    limited = plan(task, None, whole_plan, "search", max_nodes=2)
    assert limited.status == Status.NODE_LIMIT and limited.search.nodes_expanded == 2 and limited.actions == []
    check_result(task, limited)
    timed = plan(task, None, whole_plan, "search", time_limit=0.0)
    assert timed.status == Status.TIMEOUT and timed.search.nodes_expanded == 0
    event = threading.Event()
    event.set()
    assert plan(task, None, whole_plan, "search", stop_event=event).status == Status.CANCELLED
    at_goal = parse_task(ROADS_DOMAIN, roads(1, [(0, 0)]).replace("(at s0)", "(at s0) (done)"))
    solved = plan(at_goal, None, whole_plan, "search", max_nodes=0)
    assert solved.status == Status.SOLVED and solved.actions == [] and solved.search.model_calls == 0


def test_steps_are_streamed_only_once_the_plan_is_found(stepwise):
    task = parse_task(ROADS_DOMAIN, MAZE)
    items = list(stream_plan(task, None, stepwise, "search", max_steps=30))
    *steps, result = items
    assert all(isinstance(s, PlannedStep) for s in steps) and isinstance(result, PlanResult)
    assert [s.action for s in steps] == result.actions and [s.index for s in steps] == list(range(len(steps)))
    assert {s.elapsed_s for s in steps} == {result.time_to_first_action_s}  # all at once, when found
    assert result.action_times_s == [s.elapsed_s for s in steps] and result.text == format_plan(result.actions)
    failed = list(stream_plan(parse_task(ROADS_DOMAIN, UNSOLVABLE), None, stepwise, "search"))
    assert len(failed) == 1 and failed[0].status == Status.UNSOLVABLE


def test_packed_scores_equal_one_forward_pass_per_answer(whole_plan):
    model, tokenizer = whole_plan
    scorer = _Scorer(load_model(whole_plan), 0.0)
    prompt = scorer.prompt_ids("domain: oneway\ninit: (at s0)\n### Response:\n")
    answers = [scorer.answer_ids(text) for text in ("(go s0 s1)\n", "(go s0 s1)\n(go s1 s2)\n", "(finish s0)\n")]
    packed = scorer.token_logprobs(prompt, answers)
    assert scorer.calls == 1
    for answer, got in zip(answers, packed):
        with torch.inference_mode():
            logits = model(input_ids=torch.tensor([prompt + answer])).logits[0].float().log_softmax(-1)
        alone = [float(logits[len(prompt) - 1 + j, t]) for j, t in enumerate(answer)]
        assert got == pytest.approx(alone, abs=1e-4)


def test_answers_past_one_pass_are_scored_in_several_with_the_budget_checked_between(whole_plan, monkeypatch):
    scorer = _Scorer(load_model(whole_plan), 0.0)
    prompt = scorer.prompt_ids("domain: oneway\ninit: (at s0)\n### Response:\n")
    answers = [scorer.answer_ids(f"(go s{i} s{i + 1})\n") for i in range(7)]
    whole = scorer.token_logprobs(prompt, answers)
    monkeypatch.setattr(search, "PACKED_ANSWER_TOKENS", 2 * len(answers[0]))  # two answers a pass
    checks = []
    chunked = scorer.token_logprobs(prompt, answers, lambda: checks.append(1))
    assert scorer.calls == 1 + 4 and len(checks) == 3  # 7 answers: passes of 2, 2, 2, 1; a check before each but one
    for got, want in zip(chunked, whole):
        assert got == pytest.approx(want, abs=1e-4)

    def out_of_time() -> None:
        raise TimeLimitReached("the time limit ran out while scoring")

    with pytest.raises(TimeLimitReached):
        scorer.token_logprobs(prompt, answers, out_of_time)
    assert scorer.calls == 1 + 4 + 1  # stopped after the first pass


def test_greedy_choice_is_the_argmax_token_walk():
    answers = [[1, 2, 3], [1, 4], [5, 6]]
    # the second answer's own continuation is unlikely, but its first token beats the third's
    assert greedy_choice(answers, [[-0.1, -3.0, -0.1], [-0.1, -0.2], [-2.0, -0.0]]) == 1
    assert greedy_choice(answers, [[-0.1, -3.0, -0.1], [-0.1, -4.0], [-2.0, -0.0]]) == 0
    assert greedy_choice(answers, [[-3.0, -0.1, -0.1], [-3.0, -0.1], [-2.0, -9.0]]) == 2


def test_search_refuses_what_it_cannot_honour(whole_plan):
    task = parse_task(ROADS_DOMAIN, SMALL[0])
    with pytest.raises(GideonError, match="generate options"):
        plan(task, None, whole_plan, "search", num_beams=2)
    with pytest.raises(GideonError, match="stop_at_goal"):
        plan(task, None, whole_plan, "search", stop_at_goal=False)
    with pytest.raises(GideonError, match="max_nodes"):
        plan(task, None, whole_plan, "search", max_nodes=-1)
    with pytest.raises(GideonError, match="no logits processors"):
        make_processors("search", load_model(whole_plan), Simulator(task))
    assert plan(task, None, whole_plan, "state").search is None
    assert plan(task, None, whole_plan, "state").to_dict()["search"] is None


def test_cli_plan_mode_search(tmp_path, capsys):
    domain, problem = tmp_path / "d.pddl", tmp_path / "p.pddl"
    domain.write_text(ROADS_DOMAIN)
    problem.write_text(MAZE)
    code = main(["plan", str(domain), str(problem), "--mode", "search", "--json", "--any-domain", "--max-nodes", "500"])
    records = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert code == 0 and [r["type"] for r in records] == ["action"] * 6 + ["result"]
    result = records[-1]
    assert result["status"] == "solved" and result["mode"] == "search" and result["search"]["max_nodes"] == 500


# ---------------------------------------------------------------- anytime

MICONIC = domain_path("miconic")
MICONIC_2 = domains_dir() / "miconic" / "examples" / "problem_00002.pddl"  # 24 states: exhaustive in ~25 nodes
JOINT_BAR_25 = domain_path("joint_bar_25")


def long_way_round(swap: bool) -> str:
    """A road map with a 4-step plan s0 s1 s2 s3 and a 2-step one s0 s3 (``swap``: s1 and s3 trade names).

    The roads are static facts, left out of the prompt, so at s0 the model prefers the same
    line in both problems: in one of them its greedy dive takes the long way first.
    """
    a, b = (3, 1) if swap else (1, 3)
    return roads(4, [(0, a), (a, 2), (2, b), (b, b), (0, b)])


def check_anytime(task: Task, plain: PlanResult, anytime: PlanResult) -> None:
    """An anytime result against the plain search's on the same problem and bounds.

    The two searches are the same up to the first plan; after it, every plan is strictly
    shorter than the one before, and the result is the last.
    """
    check_result(task, anytime)
    stats = anytime.search
    assert stats.anytime and not plain.search.anytime and not plain.search.shortest
    found = stats.improvements
    assert [i.steps for i in found] == sorted({i.steps for i in found}, reverse=True)  # strictly decreasing
    assert all(a.nodes_expanded < b.nodes_expanded and a.elapsed_s <= b.elapsed_s for a, b in zip(found, found[1:]))
    assert anytime.to_dict()["search"]["improvements"] == [i.to_dict() for i in found]
    if not plain.solved:
        assert not found and anytime.status == plain.status
        return
    (alone,) = plain.search.improvements  # without anytime: the one plan, recorded the same way
    first = (len(plain.actions), plain.search.nodes_expanded)
    assert (alone.steps, alone.nodes_expanded) == (found[0].steps, found[0].nodes_expanded) == first
    assert anytime.solved and len(anytime.actions) == found[-1].steps <= len(plain.actions)
    if len(found) == 1:
        assert anytime.actions == plain.actions  # nothing shorter was found: the first plan stands


@pytest.mark.parametrize("family", ["whole_plan", "stepwise", "bundled"])
def test_anytime_goes_on_to_the_shorter_plan_the_greedy_dive_missed(family, request):
    model = request.getfixturevalue(family)
    found = []
    for swap in (False, True):
        task = parse_task(ROADS_DOMAIN, long_way_round(swap))
        plain = plan(task, None, model, "search", any_domain=True)
        anytime = plan(task, None, model, "search", any_domain=True, anytime=True)
        check_anytime(task, plain, anytime)
        assert anytime.search.shortest and len(anytime.actions) == shortest_plan_length(task) == 2
        found.append([i.steps for i in anytime.search.improvements])
    assert sorted(found) == [[2], [4, 2]]  # one of the dives took the long way, and search went on


@pytest.mark.parametrize("family", ["whole_plan", "stepwise"])
@pytest.mark.parametrize("problem", SMALL, ids=[f"roads{i}" for i in range(len(SMALL))])
def test_anytime_to_the_end_of_the_space_proves_the_shortest_plan(family, problem, request):
    model = request.getfixturevalue(family)
    task = parse_task(ROADS_DOMAIN, problem)
    plain = plan(task, None, model, "search", max_steps=20)
    anytime = plan(task, None, model, "search", max_steps=20, anytime=True)
    check_anytime(task, plain, anytime)
    shortest = shortest_plan_length(task)
    if shortest is None:
        assert anytime.status == Status.UNSOLVABLE and not anytime.search.shortest
    else:
        assert anytime.search.shortest and len(anytime.actions) == shortest


def test_anytime_proves_the_shortest_plan_of_a_bundled_example(bundled):
    task = load_task(MICONIC, MICONIC_2)
    plain = plan(MICONIC, MICONIC_2, bundled, "search", any_domain=True)
    anytime = plan(MICONIC, MICONIC_2, bundled, "search", any_domain=True, anytime=True)
    check_anytime(task, plain, anytime)
    assert anytime.search.shortest and len(anytime.actions) == shortest_plan_length(task)


@pytest.mark.parametrize(
    ("domain", "problem"),
    [(JOINT_BAR, JOINT_BAR_1), (JOINT_BAR_25, domains_dir() / "joint_bar_25" / "examples" / "problem_00002.pddl")],
    ids=["joint_bar", "joint_bar_25"],
)
def test_anytime_on_joint_bar_is_never_longer_and_a_limit_after_a_plan_is_solved(bundled, domain, problem):
    task = load_task(domain, problem)
    plain = plan(domain, problem, bundled, "search")
    anytime = plan(domain, problem, bundled, "search", anytime=True, max_nodes=40)
    check_anytime(task, plain, anytime)
    assert anytime.status == Status.SOLVED and anytime.search.nodes_expanded == 40 and not anytime.search.shortest


def test_anytime_hands_its_plan_back_within_the_time_limit(bundled):
    """A benchmark counts a plan returned after the limit as a timeout: anytime keeps its slowest expansion in hand."""
    result = plan(JOINT_BAR, JOINT_BAR_1, bundled, "search", anytime=True, time_limit=2.0)
    assert result.status == Status.SOLVED and not result.search.shortest  # joint_bar's space is far larger
    assert result.total_time_s <= 2.0 and result.search.improvements[-1].elapsed_s <= result.total_time_s


def test_an_anytime_search_stopped_at_its_first_plan_returns_that_plan(whole_plan):
    task = parse_task(ROADS_DOMAIN, MAZE)
    plain = plan(task, None, whole_plan, "search", max_steps=30)
    first = plain.search.nodes_expanded
    anytime = plan(task, None, whole_plan, "search", max_steps=30, anytime=True, max_nodes=first)
    check_anytime(task, plain, anytime)
    assert anytime.status == Status.SOLVED and anytime.actions == plain.actions and not anytime.search.shortest


def test_anytime_streams_the_best_plan_once_the_search_ends(stepwise):
    for swap in (False, True):  # whichever problem makes the dive take the long way
        task = parse_task(ROADS_DOMAIN, long_way_round(swap))
        *steps, result = stream_plan(task, None, stepwise, "search", anytime=True)
        if len(result.search.improvements) > 1:
            break
    assert len(result.search.improvements) == 2
    assert [s.action for s in steps] == result.actions and len(steps) == 2
    assert {s.elapsed_s for s in steps} == {result.time_to_first_action_s}  # all at once, at the end
    assert result.time_to_first_action_s >= result.search.improvements[-1].elapsed_s


def test_plan_many_runs_anytime_search_as_plan_does(whole_plan):
    from gideon_cd.lm.batch import plan_many

    tasks = [parse_task(ROADS_DOMAIN, p) for p in (*SMALL, long_way_round(False), long_way_round(True))]
    many = plan_many(tasks, whole_plan, "search", max_steps=20, anytime=True)
    for task, got in zip(tasks, many):
        alone = plan(task, None, whole_plan, "search", max_steps=20, anytime=True)
        assert got.actions == alone.actions and got.status == alone.status and got.search.anytime
        assert [i.steps for i in got.search.improvements] == [i.steps for i in alone.search.improvements]


def test_anytime_is_refused_outside_search_mode(whole_plan):
    from gideon_cd.lm.batch import plan_many, stream_plan_many

    task = parse_task(ROADS_DOMAIN, SMALL[0])
    for mode in ("free", "grammar", "state"):
        with pytest.raises(GideonError, match="anytime applies to search mode only"):
            plan(task, None, whole_plan, mode, anytime=True)
    with pytest.raises(GideonError, match="anytime applies to search mode only"):
        plan_many([task], whole_plan, "state", anytime=True)
    with pytest.raises(GideonError, match="anytime applies to search mode only"):
        next(stream_plan_many([task], whole_plan, "state", anytime=True, return_exceptions=True))
