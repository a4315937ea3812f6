"""The state constraint: exact masks against a brute-force oracle, and sampled plans always executable."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from gideon_cd.decoding.state import StateConstraintProcessor, masked_scores
from gideon_cd.errors import ModelError
from gideon_cd.lm.planning import prompt_for
from gideon_cd.pddl.plan_text import parse_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import load_task, parse_task
from gideon_cd.pddl.validate import replay
from gideon_cd.resources import domain_path, domains_dir
from tests.helpers.tiny_models import FAMILIES, near_goal_states, planning_problems, tiny

EXAMPLE = domains_dir() / "joint_bar" / "examples" / "problem_00001"
DEAD_END_DOMAIN = """(define (domain oneway) (:requirements :strips :typing) (:types spot)
  (:predicates (at ?s - spot) (road ?a ?b - spot) (done))
  (:action go :parameters (?a ?b - spot) :precondition (and (at ?a) (road ?a ?b))
    :effect (and (not (at ?a)) (at ?b)))
  (:action finish :parameters (?s - spot) :precondition (and (at ?s) (road ?s ?s)) :effect (done)))"""
DEAD_END_PROBLEM = """(define (problem p) (:domain oneway) (:objects s1 s2 s3 - spot)
  (:init (at s1) (road s1 s2) (road s2 s1) (road s1 s3)) (:goal (done)))"""


pytestmark = pytest.mark.usefixtures("one_torch_thread")


class Oracle:
    """Which texts can still become an executable plan, by direct simulation (no tree, no trie)."""

    def __init__(self, sim: Simulator, state, stop_at_goal: bool = True):
        self.sim, self.state, self.stop_at_goal = sim, state, stop_at_goal
        self._applicable: dict = {}
        self._goal: dict = {}

    def lines(self, state) -> dict[str, object]:
        if state not in self._applicable:
            self._applicable[state] = {f"{a}\n": a for a in self.sim.applicable(state)}
        return self._applicable[state]

    def goal(self, state) -> bool:
        if state not in self._goal:
            self._goal[state] = self.sim.goal_reached(state)
        return self._goal[state]

    def walk(self, text: str, state=None):
        """(state after the complete lines, partial line) or None when a complete line is not applicable."""
        state = self.state if state is None else state
        *complete, partial = text.split("\n")
        for line in complete:
            if self.stop_at_goal and self.goal(state):
                return None
            action = self.lines(state).get(line + "\n")
            if action is None:
                return None
            state = self.sim.apply(state, action)
        return state, partial

    def viable(self, text: str, state=None) -> bool:
        """Whether ``text``, written after ``state``, can still become an executable plan."""
        walked = self.walk(text, state)
        if walked is None:
            return False
        state, partial = walked
        if not partial:
            return True
        if self.stop_at_goal and self.goal(state):
            return False
        return any(line.startswith(partial) for line in self.lines(state))

    def allowed(self, text: str, texts: list, eos: int) -> set[int]:
        state, partial = self.walk(text)
        goal = self.goal(state)
        dead = not self.lines(state)
        if partial == "" and (goal and self.stop_at_goal or dead):
            return {eos}
        # every token after the walked lines: the same check as viable(text + t), without re-walking text
        ids = {i for i, t in enumerate(texts) if t is not None and self.viable(partial + t, state)}
        if partial == "" and goal:
            ids.add(eos)
        return ids


def allowed_ids(proc: StateConstraintProcessor, ids: list[int]) -> set[int]:
    prompt = [proc.eos_id] * 3  # any prompt: only what follows it counts
    proc.prompt_length = len(prompt)
    scores = torch.zeros(1, proc.vocab.vocab_size)
    out = proc(torch.tensor([prompt + ids]), scores)
    return set(torch.isfinite(out[0]).nonzero().flatten().tolist())


def random_walk(proc, oracle, tokenizer, steps: int, seed: int) -> None:
    """Follow random allowed tokens; at each step the processor's mask must equal the oracle's."""
    rng = random.Random(seed)
    texts, ids, text = proc.vocab.texts, [], ""
    for _ in range(steps):
        proc.reset()
        got = allowed_ids(proc, ids)
        assert got == oracle.allowed(text, texts, proc.eos_id), f"after {text!r}"
        choices = sorted(got - {proc.eos_id})
        if not choices:
            break
        ids.append(rng.choice(choices))
        text += texts[ids[-1]]


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("domain", ["joint_bar", "joint_bar_25"])
def test_mask_equals_oracle_on_random_walks(family, domain):
    task = load_task(domain_path(domain), domains_dir() / domain / "examples" / "problem_00002.pddl")
    sim = Simulator(task)
    tokenizer = tiny(family)[1]
    proc = StateConstraintProcessor(tokenizer, sim, avoid_loops=False)
    random_walk(proc, Oracle(sim, sim.initial_state), tokenizer, steps=25, seed=f"{family}/{domain}")


@pytest.mark.parametrize("family", FAMILIES)
def test_token_by_token_masks_equal_oracle(family):
    """As inside generate (one token a call, known prompt length): every mask is the oracle's, scores unchanged."""
    task = load_task(domain_path("joint_bar"), domains_dir() / "joint_bar" / "examples" / "problem_00002.pddl")
    sim = Simulator(task)
    tokenizer = tiny(family)[1]
    proc = StateConstraintProcessor(tokenizer, sim, avoid_loops=False, prompt_length=3)
    oracle, texts, rng = Oracle(sim, sim.initial_state), proc.vocab.texts, random.Random(11)
    prompt, ids, text = [proc.eos_id] * 3, [], ""
    for _ in range(200):  # enough for two actions even one character a token
        scores = torch.randn(1, proc.vocab.vocab_size)
        original = scores.clone()
        out = proc(torch.tensor([prompt + ids]), scores)
        got = torch.isfinite(out[0]).nonzero().flatten().tolist()
        assert set(got) == oracle.allowed(text, texts, proc.eos_id), f"after {text!r}"
        assert torch.equal(out[0, got], original[0, got])
        assert torch.equal(scores, original)  # the caller's scores are never written
        choices = sorted(set(got) - {proc.eos_id})
        if not choices:
            break
        ids.append(rng.choice(choices))
        text += texts[ids[-1]]
    assert text.count("\n") >= 2  # the walk crossed action ends


@pytest.mark.parametrize("family", FAMILIES)
def test_goal_makes_eos_the_only_choice(family):
    tokenizer = tiny(family)[1]
    task, state, rest = near_goal_states(
        EXAMPLE.parent.parent / "domain.pddl", EXAMPLE.with_suffix(".pddl"), EXAMPLE.with_suffix(".plan").read_text()
    )
    sim = Simulator(task)
    proc = StateConstraintProcessor(tokenizer, sim, initial_states=state, avoid_loops=False)
    assert proc.eos_id not in allowed_ids(proc, [])  # goal not reached yet
    ids = tokenizer(f"x{rest[0]}\n", add_special_tokens=False)["input_ids"][1:]  # no start-of-text space
    if "".join(proc.vocab.texts[i] for i in ids) != f"{rest[0]}\n":
        ids = tokenizer(f"{rest[0]}\n", add_special_tokens=False)["input_ids"]
    proc.reset()
    assert allowed_ids(proc, ids) == {proc.eos_id}
    # already at the goal: the empty plan, EOS only
    proc = StateConstraintProcessor(tokenizer, sim, initial_states=sim.apply(state, rest[0]))
    assert allowed_ids(proc, []) == {proc.eos_id}
    # without stop_at_goal the plan may go on, and EOS is allowed too
    proc = StateConstraintProcessor(tokenizer, sim, initial_states=sim.apply(state, rest[0]), stop_at_goal=False)
    assert proc.eos_id in allowed_ids(proc, []) and len(allowed_ids(proc, [])) > 1


def test_dead_end_forces_eos_and_oracle_agrees():
    task = parse_task(DEAD_END_DOMAIN, DEAD_END_PROBLEM)
    sim = Simulator(task)
    tokenizer = tiny("char")[1]
    proc = StateConstraintProcessor(tokenizer, sim, avoid_loops=False)
    ids = tokenizer("(go s1 s3)\n", add_special_tokens=False)["input_ids"]
    assert allowed_ids(proc, ids) == {proc.eos_id}
    random_walk(proc, Oracle(sim, sim.initial_state), tokenizer, steps=40, seed=3)


def test_loop_avoidance_masks_returns_unless_only_way():
    task = parse_task(DEAD_END_DOMAIN, DEAD_END_PROBLEM)
    sim = Simulator(task)
    tokenizer = tiny("char")[1]
    proc = StateConstraintProcessor(tokenizer, sim)
    go = tokenizer("(go s1 s2)\n(", add_special_tokens=False)["input_ids"]
    allowed = {proc.vocab.texts[i] for i in allowed_ids(proc, go)}
    assert allowed == {"g"}  # (go s2 s1) returns to s1 but is the only way on
    back = tokenizer("(go s1 s2)\n(go s2 s1)\n(go s1 s", add_special_tokens=False)["input_ids"]
    proc.reset()
    assert {proc.vocab.texts[i] for i in allowed_ids(proc, back)} == {"3"}  # s1 -> s2 would revisit a state
    plain = StateConstraintProcessor(tokenizer, sim, avoid_loops=False)
    assert {plain.vocab.texts[i] for i in allowed_ids(plain, back)} == {"2", "3"}


def test_step_limit_forces_eos():
    task = parse_task(DEAD_END_DOMAIN, DEAD_END_PROBLEM)
    tokenizer = tiny("char")[1]
    proc = StateConstraintProcessor(tokenizer, Simulator(task), max_steps=1)
    assert allowed_ids(proc, tokenizer("(go s1 s2)\n", add_special_tokens=False)["input_ids"]) == {proc.eos_id}


def test_violating_token_ends_the_row():
    task = parse_task(DEAD_END_DOMAIN, DEAD_END_PROBLEM)
    tokenizer = tiny("char")[1]
    proc = StateConstraintProcessor(tokenizer, Simulator(task))
    assert allowed_ids(proc, tokenizer("(fly", add_special_tokens=False)["input_ids"]) == {proc.eos_id}


def _check_rows(texts: list[str], sims: list[Simulator], states: list, ended: list[bool]) -> int:
    """Every row's complete lines execute (validator, not the processor); EOS only at goal or dead end."""
    solved = 0
    for text, sim, state, eos in zip(texts, sims, states, ended):
        complete = text[: text.rfind("\n") + 1]
        actions = parse_plan(complete).actions if complete.strip() else []
        report = replay(sim, actions, state)
        assert report.failure is None, (text, report.summary())
        if eos:
            assert text == complete
            assert report.goal_reached or not sim.applicable(report.final_state), text
            solved += report.goal_reached
    return solved


def _generate(model, tokenizer, prompts, proc, **kwargs):
    tokenizer.padding_side = "left"
    enc = tokenizer(prompts, return_tensors="pt", padding=True)
    with torch.inference_mode():
        out = model.generate(
            **enc,
            logits_processor=[proc],
            pad_token_id=tokenizer.pad_token_id,
            eos_token_id=tokenizer.eos_token_id,
            **kwargs,
        )
    start = enc["input_ids"].shape[1]
    texts, ended = [], []
    for row in out[:, start:].tolist():
        cut = next((i for i, t in enumerate(row) if t in (tokenizer.eos_token_id, tokenizer.pad_token_id)), None)
        body = row if cut is None else row[:cut]
        texts.append("".join(proc.vocab.texts[t] for t in body))
        ended.append(cut is not None)
    return texts, ended


@pytest.mark.parametrize("family", FAMILIES)
def test_sampled_left_padded_batches_are_executable(family):
    """Every domain, examples + generated problems + near-goal states, one left-padded batch, temperature 1."""
    model, tokenizer = tiny(family)
    problems = planning_problems()
    tasks = [parse_task(d, p) for _, d, p in problems]
    sims = [Simulator(t) for t in tasks]
    states = [s.initial_state for s in sims]
    for name in ("joint_bar", "joint_bar_25"):  # one step from the goal: sampling sometimes gets there
        ex = domains_dir() / name / "examples" / "problem_00001"
        task, state, _ = near_goal_states(
            domain_path(name), ex.with_suffix(".pddl"), ex.with_suffix(".plan").read_text(), 1
        )
        tasks.append(task), sims.append(Simulator(task)), states.append(state)
    prompts = [prompt_for(t, "compact", s) for t, s in zip(tasks, states)]
    repeat = 2
    proc = StateConstraintProcessor(
        tokenizer, sims, num_return_sequences=repeat, initial_states=states, prompt_length=None, max_steps=10**6
    )
    texts, ended = _generate(
        model,
        tokenizer,
        prompts,
        proc,
        do_sample=True,
        temperature=1.0,
        top_k=0,
        max_new_tokens=150 if family == "char" else 80,
        num_return_sequences=repeat,
    )
    rows = [i // repeat for i in range(len(texts))]
    solved = _check_rows(texts, [sims[i] for i in rows], [states[i] for i in rows], ended)
    assert all(t.count("\n") >= 1 or e for t, e in zip(texts, ended)), [t for t in texts if "\n" not in t]
    print(f"{family}: {sum(ended)} rows ended with EOS, {solved} reached the goal")


@pytest.mark.parametrize("family", ["byte_bpe", "sentencepiece"])
def test_beam_search_plans_are_executable(family):
    model, tokenizer = tiny(family)
    task = load_task(EXAMPLE.parent.parent / "domain.pddl", EXAMPLE.with_suffix(".pddl"))
    sim = Simulator(task)
    proc = StateConstraintProcessor(tokenizer, sim)
    texts, ended = _generate(
        model,
        tokenizer,
        [prompt_for(task, "compact")],
        proc,
        num_beams=4,
        num_return_sequences=4,
        do_sample=False,
        max_new_tokens=70,
    )
    assert len(texts) == 4
    _check_rows(texts, [sim] * 4, [sim.initial_state] * 4, ended)
    assert all(t.count("\n") >= 2 for t in texts)


def test_visited_states_of_earlier_calls_count_for_loop_avoidance():
    task = parse_task(DEAD_END_DOMAIN, DEAD_END_PROBLEM)
    sim = Simulator(task)
    tokenizer = tiny("char")[1]
    at_s2 = sim.apply(sim.initial_state, next(a for a in sim.applicable(sim.initial_state) if a.args == ("s1", "s2")))
    prefix = tokenizer("(go s1 s", add_special_tokens=False)["input_ids"]
    fresh = StateConstraintProcessor(tokenizer, sim)
    assert {fresh.vocab.texts[i] for i in allowed_ids(fresh, prefix)} == {"2", "3"}
    # a stepwise planner's second call: s2 was visited by an earlier call, so only s3 is new
    told = StateConstraintProcessor(tokenizer, sim, visited_states=[at_s2])
    assert {told.vocab.texts[i] for i in allowed_ids(told, prefix)} == {"3"}


def test_where_every_state_was_visited_only_the_least_visited_are_allowed():
    """Node counting: with no new state left, a plan does not circle through the same visited state."""
    task = parse_task(DEAD_END_DOMAIN, DEAD_END_PROBLEM)
    sim = Simulator(task)
    tokenizer = tiny("char")[1]
    go = {a.args[1]: a for a in sim.applicable(sim.initial_state)}
    at_s2, at_s3 = (sim.apply(sim.initial_state, go[s]) for s in ("s2", "s3"))
    prefix = tokenizer("(go s1 s", add_special_tokens=False)["input_ids"]
    cases = (([at_s2, at_s2, at_s3], {"3"}), ([at_s3, at_s2, at_s3], {"2"}), ([at_s2, at_s3], {"2", "3"}))
    for history, allowed in cases:
        proc = StateConstraintProcessor(tokenizer, sim, visited_states=history)
        assert {proc.vocab.texts[i] for i in allowed_ids(proc, prefix)} == allowed, history


@pytest.mark.parametrize("family", ["byte_bpe", "char"])
def test_numpy_and_torch_writers_give_the_same_new_tensor(family):
    """float32/float16 (numpy), bfloat16 and scores that need grad (torch ops): same mask, scores untouched."""
    _, tokenizer = tiny(family)
    sim = Simulator(load_task(EXAMPLE.parent.parent / "domain.pddl", EXAMPLE.with_suffix(".pddl")))
    proc = StateConstraintProcessor(tokenizer, sim)
    rng = random.Random(5)
    ids: list[int] = []
    prompt = [proc.eos_id] * 2
    proc.prompt_length = len(prompt)
    for step in range(60):
        masks = []
        variants = ((torch.float32, False), (torch.float16, False), (torch.bfloat16, False), (torch.float32, True))
        for dtype, grad in variants:
            scores = torch.randn(2, proc.vocab.vocab_size).to(dtype).requires_grad_(grad)
            original = scores.detach().clone()
            out = proc(torch.tensor([prompt + ids] * 2), scores)
            assert out is not scores and out.dtype == dtype
            assert torch.equal(scores.detach(), original)
            finite = torch.isfinite(out.detach())
            masks.append(finite)
            assert torch.equal(out.detach()[finite], original[finite])  # allowed scores are handed on unchanged
            proc.reset()
        assert all(torch.equal(masks[0], m) for m in masks[1:]), f"step {step}"
        assert torch.equal(masks[0][0], masks[0][1])
        choices = sorted(set(masks[0][0].nonzero().flatten().tolist()) - {proc.eos_id})
        if not choices:
            break
        ids.append(rng.choice(choices))


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_mask_writer_reads_non_contiguous_scores(dtype):
    """Scores that are a view (columns of a larger tensor) are read by position, and only read."""
    base = torch.randn(7, 3).to(dtype)
    scores = base.t()  # 3 rows of 7, not contiguous
    allowed = [np.array([0, 6]), np.array([2]), np.array([1, 3, 5])]
    out = masked_scores(scores, allowed)
    expected = torch.full((3, 7), float("-inf"), dtype=dtype)
    for r, ids in enumerate(allowed):
        expected[r, ids] = scores[r, ids]
    assert out.is_contiguous() and torch.equal(out, expected)
    assert torch.equal(base.t(), scores)


def test_rows_map_to_prompts_as_given():
    """A list of simulators takes rows_per_prompt = max(num_beams, num_return_sequences) consecutive rows each."""
    tokenizer = tiny("char")[1]
    one_way = Simulator(parse_task(DEAD_END_DOMAIN, DEAD_END_PROBLEM))
    joint = Simulator(load_task(EXAMPLE.parent.parent / "domain.pddl", EXAMPLE.with_suffix(".pddl")))
    proc = StateConstraintProcessor(tokenizer, [one_way, joint], num_beams=2)
    prefix = tokenizer("(", add_special_tokens=False)["input_ids"]
    proc.prompt_length = 1
    out = proc(torch.tensor([[proc.eos_id, *prefix]] * 4), torch.zeros(4, proc.vocab.vocab_size))
    first = [{proc.vocab.texts[i] for i in torch.isfinite(row).nonzero().flatten().tolist()} for row in out]
    assert first[0] == first[1] == {"g"}  # go is the one-way domain's only applicable action name
    assert first[2] == first[3] and "g" not in first[2]
    proc.reset()
    with pytest.raises(ModelError, match="num_beams"):
        proc(torch.tensor([[proc.eos_id]] * 3), torch.zeros(3, proc.vocab.vocab_size))


def test_beam_search_over_two_problems_keeps_each_rows_problem():
    model, tokenizer = tiny("byte_bpe")
    tasks = [
        load_task(domain_path(name), domains_dir() / name / "examples" / "problem_00001.pddl")
        for name in ("joint_bar", "joint_bar_25")
    ]
    sims = [Simulator(t) for t in tasks]
    proc = StateConstraintProcessor(tokenizer, sims, num_beams=3)
    texts, ended = _generate(
        model,
        tokenizer,
        [prompt_for(t, "compact") for t in tasks],
        proc,
        num_beams=3,
        num_return_sequences=2,
        do_sample=False,
        max_new_tokens=50,
    )
    assert len(texts) == 4
    rows = [0, 0, 1, 1]
    _check_rows(texts, [sims[i] for i in rows], [sims[i].initial_state for i in rows], ended)
    assert all(t.count("\n") >= 1 for t in texts)


def test_scores_kept_by_generate_are_never_overwritten():
    """With output_scores, each step's returned scores still show that step's mask after generation."""
    model, tokenizer = tiny("byte_bpe")
    task = load_task(EXAMPLE.parent.parent / "domain.pddl", EXAMPLE.with_suffix(".pddl"))
    proc = StateConstraintProcessor(tokenizer, Simulator(task))
    enc = tokenizer(prompt_for(task, "compact"), return_tensors="pt")
    torch.manual_seed(0)
    with torch.inference_mode():
        out = model.generate(
            **enc,
            logits_processor=[proc],
            do_sample=True,
            top_k=0,
            max_new_tokens=30,
            output_scores=True,
            return_dict_in_generate=True,
            pad_token_id=tokenizer.pad_token_id,
        )
    tokens = out.sequences[0, enc["input_ids"].shape[1] :].tolist()
    assert len(out.scores) == len(tokens) == 30
    assert len({s.data_ptr() for s in out.scores}) == len(out.scores)
    for step, (scores, token) in enumerate(zip(out.scores, tokens)):
        assert torch.isfinite(scores[0, token]), f"step {step}: the chosen token is masked in its own scores"


def test_one_processor_serves_consecutive_generations():
    """With prompt_length given, each new generate call starts a new plan from the initial state."""
    model, tokenizer = tiny("byte_bpe")
    task = load_task(EXAMPLE.parent.parent / "domain.pddl", EXAMPLE.with_suffix(".pddl"))
    sim = Simulator(task)
    enc = tokenizer(prompt_for(task, "compact"), return_tensors="pt")
    proc = StateConstraintProcessor(tokenizer, sim, prompt_length=enc["input_ids"].shape[1])
    for seed, new_tokens in ((0, 40), (1, 41), (2, 25)):
        torch.manual_seed(seed)
        with torch.inference_mode():
            out = model.generate(
                **enc,
                logits_processor=[proc],
                do_sample=True,
                top_k=0,
                max_new_tokens=new_tokens,
                pad_token_id=tokenizer.pad_token_id,
            )
        text = "".join(proc.vocab.texts[t] for t in out[0, enc["input_ids"].shape[1] :].tolist() if t != proc.eos_id)
        complete = text[: text.rfind("\n") + 1]
        assert replay(sim, parse_plan(complete).actions).failure is None, text


def test_preferred_actions_prune_the_first_action_where_one_of_them_is_still_allowed():
    task = parse_task(DEAD_END_DOMAIN, DEAD_END_PROBLEM)
    sim = Simulator(task)
    tokenizer = tiny("char")[1]
    by_target = {a.args[1]: a for a in sim.applicable(sim.initial_state)}
    at_s2 = sim.apply(sim.initial_state, by_target["s2"])
    prefix = tokenizer("(go s1 s", add_special_tokens=False)["input_ids"]
    pruned = StateConstraintProcessor(tokenizer, sim, preferred_actions=[by_target["s2"]])
    assert {pruned.vocab.texts[i] for i in allowed_ids(pruned, prefix)} == {"2"}
    # the preferred action leads back to a visited state: loop avoidance wins, the other action stays
    both = StateConstraintProcessor(tokenizer, sim, visited_states=[at_s2], preferred_actions=[by_target["s2"]])
    assert {both.vocab.texts[i] for i in allowed_ids(both, prefix)} == {"3"}
