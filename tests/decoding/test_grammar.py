"""Grammar mode: the per-problem grammar, and outlines' CFG processor keeping output parseable and typed."""

from __future__ import annotations

import pytest
import torch

from gideon_cd.decoding.grammar import grammar_processor, parses, plan_grammar
from gideon_cd.lm.loading import load_model
from gideon_cd.lm.planning import plan
from gideon_cd.pddl.plan_text import format_plan, read_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import load_task, parse_task
from gideon_cd.pddl.validate import check_step
from gideon_cd.resources import domain_path, domains_dir
from tests.helpers.tiny_models import FAMILIES, planning_problems, tiny

TYPE_ERRORS = {"unknown-action", "wrong-arity", "unknown-object", "wrong-type"}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.parametrize("domain", ["joint_bar", "joint_bar_25"])
def test_grammar_accepts_reference_plans_and_rejects_bad_ones(domain):
    for problem in sorted((domains_dir() / domain / "examples").glob("*.pddl")):
        task = load_task(domain_path(domain), problem)
        grammar = plan_grammar(task)
        good = format_plan(read_plan(problem.with_suffix(".plan")).actions)
        assert parses(grammar, good) and parses(grammar, "")
        first = good.splitlines()[0]
        name, *args = first[1:-1].split()
        assert not parses(grammar, f"({name} {' '.join(reversed(args))})\n") or args == args[::-1]
        assert not parses(grammar, f"(fly {' '.join(args)})\n")  # unknown action
        assert not parses(grammar, f"({name}  {' '.join(args)})\n")  # two spaces
        assert not parses(grammar, f"({name} {' '.join(args[:-1])})\n")  # arity
        assert not parses(grammar, first)  # no newline
        assert not parses(grammar, f"({name} {' '.join(args[:-1] + ['joint9'])})\n")


def test_argument_types_come_from_the_problem():
    task = load_task(domain_path("joint_bar"), domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl")
    grammar = plan_grammar(task)
    for obj in task.objects:
        assert f'"{obj}"' in grammar


@pytest.mark.parametrize("family", FAMILIES)
def test_sampled_grammar_plans_parse_and_type_check(family):
    model, tokenizer = tiny(family)
    checked = 0
    for _, domain, problem in planning_problems()[::2]:
        task = parse_task(domain, problem)
        grammar = plan_grammar(task)
        sim = Simulator(task)
        for seed in range(2):
            torch.manual_seed(seed)
            result = plan(task, None, (model, tokenizer), "grammar", max_steps=3, temperature=1.0, min_new_tokens=8)
            text = result.text if result.text.endswith("\n") or not result.text else result.text
            complete = text[: text.rfind("\n") + 1]
            assert parses(grammar, complete), text
            assert result.status in ("solved", "invalid")
            for i, action in enumerate(result.actions, 1):
                failure = check_step(sim, sim.initial_state, action, i)
                assert failure is None or failure.kind not in TYPE_ERRORS, failure
                checked += 1
            assert len(result.actions) == complete.count("\n")
    assert checked > 0


def test_mask_allows_exactly_the_grammar_continuations():
    model, tokenizer = tiny("char")
    task = load_task(domain_path("joint_bar"), domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl")
    proc = grammar_processor(load_model((model, tokenizer)), task)
    prefix = "(release-links link"
    ids = tokenizer(prefix, add_special_tokens=False)["input_ids"]
    scores = torch.zeros(1, len(tokenizer))
    for n in range(len(ids) + 1):  # feed the prefix token by token, as generate does
        out = proc(torch.tensor([[tokenizer.pad_token_id] + ids[:n]]), scores.clone())
    allowed = {tokenizer.convert_ids_to_tokens(i) for i in torch.isfinite(out[0]).nonzero().flatten().tolist()}
    assert allowed == {"1", "2", "3", "4"}


def test_beam_search_is_refused_in_grammar_mode():
    from gideon_cd.errors import GideonError

    model, tokenizer = tiny("char")
    problem = domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl"
    with pytest.raises(GideonError, match="beam"):
        plan(domain_path("joint_bar"), problem, (model, tokenizer), "grammar", num_beams=2)
