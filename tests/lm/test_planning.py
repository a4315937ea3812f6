"""plan() / stream_plan(): statuses, streaming, replanning, cancellation, bad input."""

from __future__ import annotations

import json
import threading

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gideon_cd.data.dpgc import scaled_sizes
from gideon_cd.data.generator import generate_problems
from gideon_cd.decoding.modes import Mode
from gideon_cd.errors import GideonError, InternalError, ModelError
from gideon_cd.lm.lite import load_lite_model
from gideon_cd.lm.loading import load_model
from gideon_cd.lm.planning import PlannedStep, PlanResult, Status, parse_line, plan, prompt_for, stream_plan
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import load_task, parse_task
from gideon_cd.pddl.validate import replay
from gideon_cd.resources import bundled_domains, domain_path, domains_dir, dpgc_dir
from tests.helpers.tiny_models import near_goal_states, tiny

DOMAIN = domain_path("joint_bar")
EXAMPLE = domains_dir() / "joint_bar" / "examples" / "problem_00001"
PROBLEM = EXAMPLE.with_suffix(".pddl")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def bpe():
    return tiny("byte_bpe")


def test_stream_yields_each_action_then_one_result(bpe):
    items = list(stream_plan(DOMAIN, PROBLEM, bpe, "state", max_steps=3, temperature=1.0, fallback=None))
    steps, results = items[:-1], items[-1:]
    assert all(isinstance(s, PlannedStep) for s in steps) and isinstance(results[0], PlanResult)
    result = results[0]
    assert [s.action for s in steps] == result.actions and [s.index for s in steps] == [0, 1, 2]
    assert result.status == "step-limit" and len(result.actions) == 3
    assert result.action_times_s == [s.elapsed_s for s in steps] == sorted(result.action_times_s)
    assert result.time_to_first_action_s == steps[0].elapsed_s <= result.total_time_s
    assert result.report.failure is None and result.report.executable_steps == 3
    assert result.text == "".join(f"{a}\n" for a in result.actions)
    assert result.tokens_generated >= 3
    assert result.status is Status.STEP_LIMIT and result.mode is Mode.STATE  # the enums, equal to their names
    as_json = result.to_dict()
    assert as_json["actions"] == [str(a) for a in result.actions] and as_json["steps"] == 3
    assert type(as_json["status"]) is str and as_json["status"] == "step-limit" and as_json["from_state"] == "problem"


def test_replanning_from_a_mid_plan_state_reaches_the_goal(bpe):
    task, state, rest = near_goal_states(DOMAIN, PROBLEM, EXAMPLE.with_suffix(".plan").read_text(), 1)
    sim = Simulator(task)
    solved = 0
    for seed in range(6):
        torch.manual_seed(seed)
        result = plan(DOMAIN, PROBLEM, bpe, initial_state=sorted(state), max_steps=4, temperature=1.0)
        report = replay(sim, result.actions, state)  # independent check, from the replanning state
        assert report.failure is None
        assert result.report.valid == report.valid
        solved += result.status == "solved"
        if result.status == "solved":
            assert report.goal_reached and result.text.endswith("\n")
    # also with atoms given as PDDL strings; the prompt carries the new state
    strings = [f"({' '.join(a)})" for a in state]
    prompt = prompt_for(task, "compact", state)
    assert prompt != prompt_for(task, "compact")
    result = plan(DOMAIN, PROBLEM, bpe, initial_state=strings, max_steps=1)
    assert replay(sim, result.actions, state).failure is None


def test_goal_already_true_gives_the_empty_solved_plan(bpe):
    task, state, rest = near_goal_states(DOMAIN, PROBLEM, EXAMPLE.with_suffix(".plan").read_text(), 1)
    goal_state = Simulator(task).apply(state, rest[0])
    result = plan(DOMAIN, PROBLEM, bpe, initial_state=goal_state)
    assert result.status == "solved" and result.actions == [] and result.tokens_generated == 1
    assert result.time_to_first_action_s is None


def test_gideon_prompt_replanning_rewrites_the_problem_init():
    task = load_task(DOMAIN, PROBLEM)
    sim = Simulator(task)
    state = sim.apply(sim.initial_state, sim.applicable(sim.initial_state)[0])
    prompt = prompt_for(task, "gideon", state)
    assert prompt.startswith("### Instruction:\n") and prompt.endswith("### Response:\n")
    changed = next(iter(state - sim.initial_state))
    assert f"({' '.join(changed)})" in prompt


@pytest.mark.parametrize("mode", ["free", "grammar"])
def test_free_and_grammar_output_is_validated_never_crashes(bpe, mode):
    for seed in range(3):
        torch.manual_seed(seed)
        result = plan(DOMAIN, PROBLEM, bpe, mode, max_steps=3, temperature=1.0, max_new_tokens=60)
        assert result.status in ("solved", "invalid") and result.mode == mode
        assert result.report.valid == (result.status == "solved")


def test_beam_search_through_plan(bpe):
    result = plan(DOMAIN, PROBLEM, bpe, "state", max_steps=2, num_beams=3, fallback=None)
    assert result.status == "step-limit" and len(result.actions) == 2 and result.report.failure is None


def test_cancel_and_timeout(bpe):
    event = threading.Event()
    event.set()
    assert plan(DOMAIN, PROBLEM, bpe, max_steps=50, stop_event=event, temperature=1.0).status == "cancelled"
    assert plan(DOMAIN, PROBLEM, bpe, max_steps=50, time_limit=0.0, temperature=1.0).status == "timeout"


def test_closing_the_stream_stops_generation(bpe):
    stream = stream_plan(DOMAIN, PROBLEM, bpe, max_steps=100, temperature=1.0)
    first = next(stream)
    assert isinstance(first, PlannedStep)
    stream.close()  # returns once the worker, seeing the closed flag at its next token, has ended
    assert not [t for t in threading.enumerate() if t.name == "gideon-cd-generate"]


def test_bad_arguments_are_gideon_errors(bpe):
    with pytest.raises(GideonError, match="unknown decoding mode"):
        plan(DOMAIN, PROBLEM, bpe, "magic")
    with pytest.raises(GideonError, match="unknown predicate"):
        plan(DOMAIN, PROBLEM, bpe, initial_state=["(flying link1)"])
    with pytest.raises(GideonError, match="unknown object"):
        plan(DOMAIN, PROBLEM, bpe, initial_state=[("in-centre", "link99")])
    with pytest.raises(GideonError):
        plan("(define (domain", PROBLEM, bpe)


def test_a_crash_inside_generation_is_an_internal_error_not_bad_input(bpe):
    def boom(input_ids, scores):
        raise RuntimeError("processor exploded")

    with pytest.raises(InternalError, match="generation failed: RuntimeError: processor exploded"):
        plan(DOMAIN, PROBLEM, bpe, max_steps=3, logits_processor=[boom])
    with pytest.raises(GideonError) as bad_input:  # the user's mistakes stay plain GideonErrors
        plan(DOMAIN, PROBLEM, bpe, "magic")
    assert not isinstance(bad_input.value, InternalError)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=80))
def test_parse_line_never_raises(text):
    action = parse_line(text)
    assert action is None or isinstance(action, GroundAction)


def test_parse_line_accepts_canonical_and_other_spellings():
    assert parse_line("(move a b)") == GroundAction("move", ("a", "b"))
    assert parse_line("0.001: (MOVE A B) [1]") == GroundAction("move", ("a", "b"))
    assert parse_line("(move a") is None and parse_line("garbage") is None and parse_line("") is None


def test_bundled_default_model_plans_executably():
    """``model=None`` is the model shipped in the package; its state-mode steps are executable."""
    from gideon_cd.resources import default_model_dir

    if not (default_model_dir() / "config.json").is_file():
        with pytest.raises(ModelError, match="no bundled model yet"):
            load_model(None)
        return
    loaded = load_model(None)
    assert loaded.prompt_format == "ranked-best"
    own = set(loaded.domains) - set(bundled_domains())  # one model of every bundled domain (#13)
    assert set(bundled_domains()) <= set(loaded.domains) and own == set(loaded.extra["domain_texts"])
    assert {"childsnack", "floortile", "rover", "satellite", "sokoban", "transport"} <= own  # the IPC 2023 six (#38)
    # the README's main command: the bundled model solves the bundled example it streams
    result = plan(DOMAIN, PROBLEM, model=None, max_steps=50)
    report = replay(Simulator(load_task(DOMAIN, PROBLEM)), result.actions)
    assert result.status == "solved" and report.valid and report.executable_steps == len(result.actions)
    for name in bundled_domains():  # and the first example of every other bundled domain
        domain, problem = domain_path(name), sorted(domain_path(name).parent.glob("examples/*.pddl"))[0]
        result = plan(domain, problem, model=loaded, max_steps=100)
        assert result.status == "solved" and replay(Simulator(load_task(domain, problem)), result.actions).valid, name


# --- stepwise (``step`` prompt format) models: one generation per action, prompted with the state


@pytest.fixture(scope="module")
def stepwise():
    from tests.helpers.tiny_models import build_model

    tokenizer = tiny("byte_bpe")[1]
    return build_model(tokenizer, seed=1, prompt_format="step"), tokenizer


def test_stepwise_model_is_prompted_with_each_new_state(stepwise, monkeypatch):
    import gideon_cd.lm.stepwise as stepwise_runs

    prompts: list[str] = []
    real = stepwise_runs.build_prompt

    def recording(task, fmt, state=None, sim=None, **options):
        prompts.append(fmt)
        return real(task, fmt, state, sim, **options)

    monkeypatch.setattr(stepwise_runs, "build_prompt", recording)
    torch.manual_seed(0)
    result = plan(DOMAIN, PROBLEM, stepwise, "state", max_steps=4, temperature=1.0, fallback=None)
    task = load_task(DOMAIN, PROBLEM)
    sim = Simulator(task)
    assert result.status == "step-limit" and len(result.actions) == 4 and result.report.failure is None
    assert prompts == ["step"] * 4  # one generation per action
    states = [sim.initial_state]
    for action in result.actions:
        states.append(sim.apply(states[-1], action))
    assert len(set(states)) == len(states)  # loop avoidance spans the calls
    assert result.text == "".join(f"{a}\n" for a in result.actions)
    assert result.action_times_s == sorted(result.action_times_s) and result.tokens_generated >= 4


@pytest.mark.parametrize("mode", ["state", "free", "grammar"])
def test_stepwise_plans_are_validated_in_every_mode(stepwise, mode):
    sim = Simulator(load_task(DOMAIN, PROBLEM))
    for seed in range(3):
        torch.manual_seed(seed)
        items = list(stream_plan(DOMAIN, PROBLEM, stepwise, mode, max_steps=3, temperature=1.0))
        result = items[-1]
        assert [s.action for s in items[:-1]] == result.actions[: len(items) - 1]
        assert result.report == replay(sim, result.actions)
        if mode == "state":
            assert result.status in ("solved", "step-limit") and result.report.failure is None
        else:
            assert result.status in ("solved", "invalid", "step-limit")
            assert (result.status == "invalid") == (result.report.failure is not None or not result.actions)


def test_stepwise_dead_end_ends_the_plan_without_looping():
    from tests.decoding.test_state_constraint import DEAD_END_DOMAIN, DEAD_END_PROBLEM
    from tests.helpers.tiny_models import build_model

    tokenizer = tiny("char")[1]
    model = build_model(tokenizer, seed=2, prompt_format="step")
    for seed in range(4):
        torch.manual_seed(seed)
        task = parse_task(DEAD_END_DOMAIN, DEAD_END_PROBLEM)
        result = plan(task, None, (model, tokenizer), max_steps=20, temperature=1.0, fallback=None)
        # s1 -> s2 -> s1 may be forced once, but never again: then s3, a dead end
        assert result.status == "dead-end" and len(result.actions) in (1, 3)
        assert str(result.actions[-1]) == "(go s1 s3)"


def test_stepwise_replanning_and_goal_already_true(stepwise):
    task, state, rest = near_goal_states(DOMAIN, PROBLEM, EXAMPLE.with_suffix(".plan").read_text(), 1)
    goal_state = Simulator(task).apply(state, rest[0])
    done = plan(DOMAIN, PROBLEM, stepwise, initial_state=goal_state)
    assert done.status == "solved" and done.actions == [] and done.tokens_generated == 0
    result = plan(DOMAIN, PROBLEM, stepwise, initial_state=sorted(state), max_steps=1)
    assert result.report == replay(Simulator(task), result.actions, state) and result.report.failure is None


def test_stepwise_cancel_and_timeout(stepwise):
    event = threading.Event()
    event.set()
    assert plan(DOMAIN, PROBLEM, stepwise, max_steps=50, stop_event=event).status == "cancelled"
    assert plan(DOMAIN, PROBLEM, stepwise, max_steps=50, time_limit=0.0).status == "timeout"


def test_state_mode_prunes_a_ranked_model_to_its_prompts_line_where_its_check_allows():
    """Helpful-action pruning: each step of a ``ranked-best`` model is one of the state's helpful actions where one
    is new, in a domain whose recorded pruning check allows it; not with ``helpful_pruning=False``, nor where it
    does not."""
    from gideon_cd.lm.prompts import helpful_set
    from tests.helpers.tiny_models import build_model

    tokenizer = tiny("byte_bpe")[1]
    domain = domain_path("gripper")
    problem = sorted(domain.parent.glob("examples/*.pddl"))[0]
    sim = Simulator(load_task(domain, problem))

    def off_line_steps(check: dict, pruning: bool) -> int:
        model = build_model(
            tokenizer, seed=2, prompt_format="ranked-best", gideon_domains=["gripper"], gideon_pruning_check=check
        )
        strays = 0
        for seed in range(3):
            torch.manual_seed(seed)
            options = {"max_steps": 8, "temperature": 1.0, "helpful_pruning": pruning, "fallback": None}
            result = plan(domain, problem, (model, tokenizer), "state", **options)  # the model's own steps
            state, seen = sim.initial_state, {sim.initial_state}
            for action in result.actions:
                line = helpful_set(sim, "ranked-best", state)
                if any(sim.apply(state, a) not in seen for a in line):  # one of the line's actions was allowed
                    strays += action not in line
                state = sim.apply(state, action)
                seen.add(state)
        return strays

    allows = {"gripper": {"problems": 2, "pruned": 2, "unpruned": 1}}
    refuses = {"gripper": {"problems": 2, "pruned": 0, "unpruned": 1}}
    assert off_line_steps(allows, pruning=True) == 0
    assert off_line_steps(allows, pruning=False) > 0, "an untrained model left alone strays from the line"
    assert off_line_steps(refuses, pruning=True) > 0, "the pruned walk lost problems: no pruning in this domain"


def test_the_bundled_model_prunes_every_domain_but_spanner():
    """Its pruning check (bench/pruning_check.py): a pruned walk loses spanner problems, no others."""
    from gideon_cd.lm.recognition import model_prunes_line

    loaded = load_model(None)
    assert {d for d in loaded.domains if not model_prunes_line(loaded, d)} == {"spanner"}


TOWER_TO_REBUILD = """(define (problem rebuild) (:domain blocksworld) (:objects b1 b2 b3 b4 b5 b6)
  (:init (handempty) (ontable b1) (on b5 b1) (clear b5) (ontable b2) (on b6 b2) (on b3 b6) (on b4 b3) (clear b4))
  (:goal (and (on b4 b3) (on b1 b4) (on b2 b1) (on b5 b2))))"""


def test_the_bundled_model_does_not_circle_once_every_next_state_was_visited():
    """A goal tower whose base is under the others: the bundled model stacks b1 on b4 early and, when every
    action led back to a visited state, took pick-up/put-down of b5 to the step limit; node counting
    (the least visited states only) makes it rebuild the tower."""
    task = parse_task(domain_path("blocksworld").read_text(), TOWER_TO_REBUILD)
    result = plan(task, model=load_lite_model(), max_steps=300)
    assert result.status == "solved" and result.report.valid


def test_plan_shortens_the_plan_it_returns_and_stream_plan_streams_the_steps_as_written():
    """On the same tower the model's 50 steps hold a detour; plan() returns the plan without the actions its
    goal does not need, stream_plan() the steps as written, and with shorten=True a shortened result after them."""
    task = parse_task(domain_path("blocksworld").read_text(), TOWER_TO_REBUILD)
    model = load_lite_model()
    items = list(stream_plan(task, model=model, max_steps=300))
    steps, written = [i.action for i in items[:-1]], items[-1]
    assert written.actions == steps and written.shortened_from is None
    short = plan(task, model=model, max_steps=300)
    assert short.solved and short.report.valid and short.shortened_from == len(steps) > len(short.actions)
    assert short.to_dict()["shortened_from"] == len(steps)
    assert plan(task, model=model, max_steps=300, shorten=False).actions == steps
    streamed = list(stream_plan(task, model=model, max_steps=300, shorten=True))
    assert [i.action for i in streamed[:-1]] == steps and streamed[-1].actions == short.actions
    kept = streamed[-1].action_times_s  # each kept action keeps the time it was written at
    assert len(kept) == len(short.actions) and set(kept) <= {i.elapsed_s for i in streamed[:-1]}


# The default plan: the model's state-mode walk, then the builtin h_FF search where it ends short (lm/fallback.py).

BLOCKS = domain_path("blocksworld")
BLOCKS_PROBLEM = domains_dir() / "blocksworld" / "examples" / "problem_00003.pddl"
SPANNER = domain_path("spanner")
SPANNER_PROBLEM = domains_dir() / "spanner" / "examples" / "problem_00002.pddl"

ONE_WAY_DOMAIN = """(define (domain one-way)
  (:requirements :strips :typing :negative-preconditions)
  (:types place)
  (:predicates (at ?p - place) (road ?from ?to - place) (key-at ?p - place) (have-key) (door ?p - place) (open)
               (box-shut ?p - place) (have-bar) (bar-at ?p - place))
  (:action go :parameters (?from ?to - place) :precondition (and (at ?from) (road ?from ?to))
    :effect (and (at ?to) (not (at ?from))))
  (:action fetch :parameters (?p - place) :precondition (and (at ?p) (bar-at ?p))
    :effect (and (have-bar) (not (bar-at ?p))))
  (:action pry :parameters (?p - place) :precondition (and (at ?p) (have-bar) (box-shut ?p))
    :effect (not (box-shut ?p)))
  (:action take :parameters (?p - place) :precondition (and (at ?p) (key-at ?p) (not (box-shut ?p)))
    :effect (and (have-key) (not (key-at ?p))))
  (:action unlock :parameters (?p - place) :precondition (and (at ?p) (door ?p) (have-key)) :effect (open)))
"""
ONE_WAY_PROBLEM = """(define (problem one-way-1) (:domain one-way) (:objects p0 p1 - place)
  (:init (at p0) (road p0 p1) (key-at p0) (box-shut p0) (bar-at p0) (door p1))
  (:goal (open)))
"""  # the road is one way: going before the key is taken leads into a dead end


def _streamed(items: list) -> tuple[list[PlannedStep], PlanResult]:
    assert isinstance(items[-1], PlanResult) and all(isinstance(i, PlannedStep) for i in items[:-1])
    return items[:-1], items[-1]


def test_a_walk_at_its_step_limit_hands_over_to_the_search_and_its_steps_stream_after_the_models():
    walked = plan(BLOCKS, BLOCKS_PROBLEM, max_steps=2, fallback=None)  # as before the fallback: the model alone
    assert walked.status == "step-limit" and len(walked.actions) == 2
    assert walked.found_by is None and walked.search_steps is None
    steps, result = _streamed(list(stream_plan(BLOCKS, BLOCKS_PROBLEM, max_steps=2)))
    assert result.status == "solved" and result.report.valid and result.found_by == "model+search"
    assert [s.action for s in steps] == result.actions  # as written, the model's two first: the stream is the plan
    assert result.actions[:2] == walked.actions and [s.index for s in steps] == list(range(len(steps)))
    assert result.search_steps == len(result.actions) - 2 > 0 and result.mode == "state"
    assert result.text == "".join(f"{a}\n" for a in result.actions)  # as written, line by line: a strict reader's
    assert result.time_to_first_action_s == steps[0].elapsed_s < steps[2].elapsed_s <= result.total_time_s
    assert replay(Simulator(load_task(BLOCKS, BLOCKS_PROBLEM)), result.actions).valid
    as_json = result.to_dict()
    assert as_json["found_by"] == "model+search" and as_json["search_steps"] == result.search_steps
    whole = plan(BLOCKS, BLOCKS_PROBLEM, max_steps=2)  # plan() shortens: written counts stay the walk's + search's
    assert whole.solved and whole.found_by == "model+search" and whole.actions[:2] == walked.actions
    assert (whole.shortened_from or len(whole.actions)) == 2 + whole.search_steps


def test_a_model_that_solves_alone_is_named_and_the_free_and_search_modes_never_fall_back():
    alone = plan(domain_path("gripper"), domains_dir() / "gripper" / "examples" / "problem_00001.pddl")
    assert alone.solved and alone.found_by == "model" and alone.search_steps is None
    assert alone.to_dict()["found_by"] == "model"
    for mode in ("free", "grammar"):
        unaided = plan(BLOCKS, BLOCKS_PROBLEM, mode=mode, max_steps=2)
        assert unaided.search_steps is None and unaided.found_by in (None, "model")
    searched = plan(BLOCKS, BLOCKS_PROBLEM, mode="search")
    assert searched.solved and searched.found_by == "model" and searched.search_steps is None


def test_a_walk_into_a_dead_end_is_searched_again_from_the_start_only_where_the_plan_comes_whole():
    task = parse_task(ONE_WAY_DOMAIN, ONE_WAY_PROBLEM)
    walked = plan(task, None, any_domain=True, max_steps=3, fallback=None)
    assert walked.status == "dead-end" and [str(a) for a in walked.actions] == ["(go p0 p1)"]  # the premise
    whole = plan(task, None, any_domain=True, max_steps=3)
    assert whole.solved and whole.found_by == "search" and str(whole.actions[0]) != "(go p0 p1)"
    assert replay(Simulator(task), whole.actions).valid and whole.search_steps == len(whole.actions)
    steps, streamed = _streamed(list(stream_plan(task, None, any_domain=True, max_steps=3)))
    assert streamed.status == "dead-end" and streamed.search_steps == 0  # the search proved it: nothing reachable
    assert [s.action for s in steps] == streamed.actions == walked.actions  # what was sent stays the result
    again = list(stream_plan(task, None, any_domain=True, max_steps=3, restart_search=True))
    assert again[-1].found_by == "search" and [i.action for i in again[:-1]] == walked.actions  # asked: steps no prefix


def test_the_fallback_keeps_to_the_time_limit_and_stops_at_once_when_cancelled():
    event = threading.Event()
    event.set()
    assert plan(BLOCKS, BLOCKS_PROBLEM, max_steps=2, stop_event=event).status == "cancelled"
    assert plan(BLOCKS, BLOCKS_PROBLEM, max_steps=2, time_limit=0.0).status == "timeout"


@pytest.mark.parametrize("factor", [None, 1.25])
def test_a_walk_whose_length_and_h_ff_left_pass_its_factor_times_its_first_h_ff_hands_over(factor):
    """The detour rule: steps taken plus h_FF left above the factor (DETOUR_FACTOR unless given) x the first h_FF."""
    from gideon_cd.lm.fallback import DETOUR_FACTOR, Progress
    from gideon_cd.planners.helpful import evaluation

    sim = Simulator(load_task(BLOCKS, BLOCKS_PROBLEM))
    h = evaluation(sim, sim.initial_state)[0]
    within = int((factor or DETOUR_FACTOR) * h - h)  # steps on the spot that keep steps + h within the factor
    progress = Progress(factor)
    assert not any(progress.stalled(sim, sim.initial_state) for _ in range(within + 1))  # the first state, then those
    assert progress.stalled(sim, sim.initial_state)  # one step more than that: handed over


def test_the_detour_factor_is_a_domains_recorded_plan_over_h_ff_ratio_with_a_margin_and_bounds():
    from gideon_cd.lm.fallback import DETOUR_FACTOR, DETOUR_MARGIN, DETOUR_MIN, detour_factor
    from gideon_cd.lm.loading import load_model
    from gideon_cd.lm.recognition import model_detour_factor, model_view

    assert detour_factor({"problems": 40, "ratio": 1.17}) == pytest.approx(DETOUR_MARGIN * 1.17)
    assert detour_factor({"ratio": 1.0}) == DETOUR_MIN and detour_factor({"ratio": 3.0}) == DETOUR_FACTOR
    assert detour_factor(None) == detour_factor({"ratio": "x"}) == detour_factor({}) == DETOUR_FACTOR  # none recorded
    bundled = load_model()
    assert model_detour_factor(bundled, "blocksworld") == DETOUR_FACTOR  # a relaxed plan is about half a plan there
    assert model_detour_factor(bundled, "miconic") < 1.5 and model_detour_factor(bundled, "not-a-domain") == 2.0
    miconic = sorted((domains_dir() / "miconic" / "examples").glob("problem_*.pddl"))[0]
    view = model_view(load_task(domain_path("miconic"), miconic), bundled)  # what the plan's walk is given
    assert view.detour_factor == model_detour_factor(bundled, "miconic")


def test_the_searchs_steps_are_shortened_before_they_stream():
    """What the search adds after the walk is written shortened: no action of it can be left out."""
    from gideon_cd.pddl.shorten import shorten_plan

    steps, result = _streamed(list(stream_plan(BLOCKS, BLOCKS_PROBLEM, max_steps=2)))
    sim = Simulator(load_task(BLOCKS, BLOCKS_PROBLEM))
    suffix = result.actions[2:]
    assert result.search_steps == len(suffix) > 0 and [s.action for s in steps][2:] == suffix
    state = replay(sim, result.actions[:2]).final_state
    assert shorten_plan(sim, suffix, state) == suffix


def test_a_walk_too_slow_to_reach_the_goal_in_its_time_hands_over():
    """At the seconds a step has taken so far, the h_FF steps left must fit in the walk's time left."""
    from gideon_cd.lm.fallback import PACE_MIN_STEPS, Pace, Progress
    from gideon_cd.planners.helpful import evaluation

    sim = Simulator(load_task(BLOCKS, BLOCKS_PROBLEM))
    h, _ = evaluation(sim, sim.initial_state)
    assert h > 1
    assert not Progress().stalled(sim, sim.initial_state, Pace(steps=2, elapsed_s=1.0, left_s=h / 2 + 0.1))
    assert Progress().stalled(sim, sim.initial_state, Pace(steps=2, elapsed_s=1.0, left_s=h / 2 - 0.1))
    too_few = PACE_MIN_STEPS - 1  # steps after the first: the first grounds and names the task, so it is not timed
    assert not Progress().stalled(sim, sim.initial_state, Pace(steps=too_few, elapsed_s=9.0, left_s=0.1))


def test_a_walk_on_pace_to_end_within_the_whole_time_limit_may_go_on_past_its_share():
    """At its seconds a step and the steps its h_FF has fallen at so far, the steps left must fit in the whole time
    limit less its reserve; a walk whose h_FF has not fallen is never on pace."""
    from gideon_cd.lm.fallback import RESERVE_SHARE, Pace, Progress
    from gideon_cd.planners.builtin import search_from

    sim = Simulator(load_task(SPANNER, SPANNER_PROBLEM))
    state, progress = sim.initial_state, Progress()
    actions = search_from(sim)
    for action in actions[: len(actions) // 2]:
        progress.stalled(sim, state)
        state = sim.apply(state, action)
    steps = progress.steps
    assert progress.first > progress.best > 0  # its h_FF has fallen, and the goal is still ahead
    need = progress.best * max(1.0, steps / (progress.first - progress.best)) * 0.1  # seconds, at 0.1 s a step
    reserve = RESERVE_SHARE * 60.0
    assert progress.on_pace(Pace(steps, steps * 0.1, left_s=-1.0, whole_left_s=need + reserve + 0.01, limit_s=60.0))
    assert not progress.on_pace(Pace(steps, steps * 0.1, left_s=-1.0, whole_left_s=need + reserve - 0.01, limit_s=60.0))
    still = Progress()
    for _ in range(5):
        still.stalled(sim, sim.initial_state)
    assert not still.on_pace(Pace(4, 0.4, left_s=-1.0, whole_left_s=59.0, limit_s=60.0))


def test_a_walk_on_pace_goes_on_past_max_steps_where_a_search_follows_and_stops_there_alone():
    """The default: the model's walk on spanner (h_FF falling, time to spare) writes the whole plan past
    ``max_steps``; with no search to follow, ``max_steps`` ends it."""
    followed = plan(SPANNER, SPANNER_PROBLEM, max_steps=4)
    assert followed.status == "solved" and followed.found_by == "model" and not followed.search_steps
    assert len(followed.shortened_from or followed.actions) > 4
    alone = plan(SPANNER, SPANNER_PROBLEM, max_steps=4, fallback=None)
    assert alone.status == "step-limit" and len(alone.actions) == 4


@pytest.mark.slow
def test_a_walk_whose_first_step_is_slow_keeps_going_when_its_later_steps_are_fast():
    """Spanner at 5x the training size: the first step reads, grounds and names the task (seconds), the rest
    take milliseconds, and the model's walk (which no h_FF search replaces on spanner) reaches the goal."""
    config = json.loads((dpgc_dir() / "spanner.json").read_text())
    drawn = next(generate_problems(domain_path("spanner"), scaled_sizes(config, 5.0), 1, seed=777))
    result = plan(parse_task(domain_path("spanner").read_text(), drawn.text, cache=False))
    assert result.status == "solved" and result.found_by == "model"


def test_a_walk_whose_h_ff_stops_improving_stalls_and_a_better_state_resets_the_count():
    from gideon_cd.lm.fallback import STALL_STEPS, Progress
    from gideon_cd.planners.builtin import search_from
    from gideon_cd.planners.helpful import evaluation

    config = json.loads((dpgc_dir() / "blocksworld.json").read_text())
    drawn = next(generate_problems(BLOCKS, scaled_sizes(config, 4.0), 1, seed=5))  # 40 blocks
    sim = Simulator(parse_task(BLOCKS.read_text(), drawn.text))
    assert evaluation(sim, sim.initial_state)[0] > STALL_STEPS + 1  # so no detour ends the walk first
    progress = Progress()
    assert not any(progress.stalled(sim, sim.initial_state) for _ in range(STALL_STEPS))
    assert progress.stalled(sim, sim.initial_state)  # STALL_STEPS steps gone by without a new best h_FF
    assert not progress.stalled(sim, replay(sim, search_from(sim)).final_state)  # the goal: h 0, a new best


SATELLITE_PROBLEM = """(define (problem two-images) (:domain satellite)
  (:objects sat1 - satellite cam1 cam2 - instrument north star east - direction infrared thermal - mode)
  (:init (on_board cam1 sat1) (on_board cam2 sat1) (supports cam1 infrared) (supports cam2 thermal)
         (calibration_target cam1 star) (calibration_target cam2 star) (pointing sat1 north) (power_avail sat1))
  (:goal (and (have_image east infrared) (have_image north thermal))))"""


def test_the_bundled_model_plans_a_learned_ipc_domain_it_records_the_text_of(tmp_path):
    """The bundled model learned the IPC 2023 satellite domain (#38): a problem of ours in it is planned by the
    model's own walk, not refused, and its plan holds."""
    from gideon_cd.resources import default_model_dir

    texts = json.loads((default_model_dir() / "config.json").read_text())["gideon_domain_texts"]
    domain, problem = tmp_path / "domain.pddl", tmp_path / "problem.pddl"
    domain.write_text(texts["satellite"])
    problem.write_text(SATELLITE_PROBLEM)
    result = plan(domain, problem, fallback=None)  # the default model, on the runtime plan() picks
    assert result.status == "solved" and result.report.valid and result.found_by == "model"


def test_a_plan_from_a_given_state_grounds_from_that_state_not_from_the_problems_init():
    """A task of this many fluent atoms is grounded from its initial state (:func:`grounds_from_init`), so a plan
    from another state must ground from that one: here every spanner lies where the man starts, where the
    problem's init never lets one be. Grounded from the init, the search had no pick-up there and called the
    problem unsolvable."""
    from gideon_cd.planners.grounding import grounds_from_init

    places, spanners = [f"l{i}" for i in range(1, 31)], [f"s{i}" for i in range(1, 51)]
    links = " ".join(f"(link {a} {b})" for a, b in zip(places, places[1:], strict=False))
    objects = f"{' '.join(places)} - location bob - man {' '.join(spanners)} - spanner n1 - nut"
    init = " ".join(f"(at {s} {places[1 + i % 29]}) (useable {s})" for i, s in enumerate(spanners))
    text = f"(define (problem corridor) (:domain spanner) (:objects {objects}) (:init {links} (at bob l1) {init}"
    task = parse_task(SPANNER.read_text(), text + " (at n1 l30) (loose n1)) (:goal (tightened n1)))")
    assert grounds_from_init(task)
    given = ["(at bob l1)", *(f"(at {s} l1)" for s in spanners), *(f"(useable {s})" for s in spanners)]
    result = plan(task, initial_state=[*given, "(at n1 l30)", "(loose n1)"], max_steps=0)  # the search alone
    assert result.status == "solved" and result.report.valid and result.found_by == "search"
