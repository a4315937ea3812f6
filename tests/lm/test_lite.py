"""The lite runtime (numpy, no torch): transformers' logits, tokens and greedy plans, without importing torch."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gideon_cd.decoding.vocab import token_texts
from gideon_cd.errors import GideonError, ModelError
from gideon_cd.lm.batch import plan_many
from gideon_cd.lm.lite import LiteQwen2, RowsCache, load_lite_model, read_safetensors
from gideon_cd.lm.loading import load_model
from gideon_cd.lm.planning import plan
from gideon_cd.lm.prompts import answer_ids, prompt_ids
from gideon_cd.pddl.task import load_task
from gideon_cd.resources import bundled_domains, default_model_dir, domain_path, domains_dir
from tests.helpers.tiny_models import build_model, build_tokenizer

pytestmark = pytest.mark.usefixtures("one_torch_thread")
ROOT = Path(__file__).resolve().parents[2]
TEXTS = ("(:init (at ball1 rooma))\n(move rooma roomb)\n", "todo: (on b1 b2)\n(pick-up b3)\n", "ü é)\n(")


@pytest.fixture(scope="module")
def bundled():
    return load_lite_model(None), load_model(None, device="cpu")


@pytest.fixture(scope="module")
def untied_bf16(tmp_path_factory):
    """A tiny Qwen2 unlike the bundled one: its own output matrix, 3 query heads a key head, bfloat16 weights."""
    import torch

    tokenizer = build_tokenizer("byte_bpe", extra_tokens=(")\n(",))
    options = {"intermediate_size": 80, "num_attention_heads": 6, "tie_word_embeddings": False, "rope_theta": 500.0}
    model = build_model(tokenizer, seed=3, hidden=48, **options).to(torch.bfloat16)
    folder = tmp_path_factory.mktemp("untied") / "model"
    model.save_pretrained(folder)
    tokenizer.save_pretrained(folder)
    return folder


def torch_logits(model, ids: list[int]):
    import torch

    with torch.inference_mode():
        return model(torch.tensor([ids])).logits[0].float().numpy()


def test_logits_match_transformers_prefill_and_cached_steps(bundled):
    """The prompt in one call, then one token at a time from the cache: each position's logits as transformers'."""
    lite, reference = bundled
    ids = prompt_ids(lite.tokenizer, TEXTS[0] + TEXTS[1])
    expected = torch_logits(reference.model, ids)
    cache = lite.model.new_cache()
    got = [lite.model.forward(ids[:-3], cache)] + [lite.model.forward([t], cache) for t in ids[-3:]]
    for logits, position in zip(got, range(len(ids) - 4, len(ids))):
        assert np.abs(logits - expected[position]).max() < 1e-4
        assert logits.argmax() == expected[position].argmax()


def test_untied_grouped_bfloat16_model_matches(untied_bf16):
    """Other shapes than the bundled model's: a separate lm_head, 3 query heads per key head, bf16 on disk."""
    import torch
    from transformers import AutoModelForCausalLM

    lite = load_lite_model(untied_bf16)
    assert "lm_head.weight" in read_safetensors(untied_bf16 / "model.safetensors")
    reference = AutoModelForCausalLM.from_pretrained(untied_bf16, dtype=torch.float32).eval()
    ids = prompt_ids(lite.tokenizer, TEXTS[0])
    expected = torch_logits(reference, ids)[-1]
    assert np.abs(lite.model.forward(ids, lite.model.new_cache()) - expected).max() < 1e-3


def test_packed_rows_match_one_sequence(bundled):
    """Search mode's packed row: a token that sees only its own branch gets that branch's logits alone."""
    model = bundled[0].model
    shared, first, second = [5, 9, 12, 7], [20, 21], [30, 31, 32]
    ids = shared + first + second
    positions = list(range(6)) + [4, 5, 6]
    visible = np.tri(len(ids), dtype=bool)
    visible[6:, 4:6] = False  # the second branch does not see the first
    packed = model.packed_logits(ids, positions, visible, keep=len(ids))
    for branch, rows in ((shared + first, slice(0, 6)), (shared + second, [0, 1, 2, 3, 6, 7, 8])):
        for row, prefix_len in zip(np.arange(len(ids))[rows], range(1, len(branch) + 1)):
            alone = model.forward(branch[:prefix_len], model.new_cache())
            assert np.abs(packed[row] - alone).max() < 1e-4


def test_tokenizer_reads_as_transformers_does(bundled):
    lite, reference = bundled
    for text in TEXTS:
        assert prompt_ids(lite.tokenizer, text) == prompt_ids(reference.tokenizer, text)
        assert answer_ids(lite.tokenizer, text) == answer_ids(reference.tokenizer, text)
    assert token_texts(lite.tokenizer) == token_texts(reference.tokenizer)
    assert (lite.tokenizer.eos_token_id, lite.tokenizer.pad_token_id) == (
        reference.tokenizer.eos_token_id,
        reference.tokenizer.pad_token_id,
    )
    assert lite.prompt_format == reference.prompt_format and lite.domains == reference.domains


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["state", "search"])
def test_greedy_plans_identical_to_transformers(bundled, mode):
    """An example of every bundled domain (other domains than the model's too): the same actions, statuses, tokens."""
    lite, reference = bundled
    for name in bundled_domains():
        problem = sorted((Path(domains_dir()) / name / "examples").glob("*.pddl"))[0]
        task = load_task(domain_path(name), problem)
        options = {"any_domain": True, "max_steps": 3, "max_nodes": 3}  # every token and score of 3 steps or nodes
        ours, theirs = plan(task, None, lite, mode, **options), plan(task, None, reference, mode, **options)
        assert (ours.actions, ours.status) == (theirs.actions, theirs.status)
        assert ours.tokens_generated == theirs.tokens_generated
        assert ours.report.valid == theirs.report.valid


def test_joint_bar_example_solved_as_transformers_solves_it(bundled):
    lite, reference = bundled
    problem = domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl"
    ours = plan(domain_path("joint_bar"), problem, lite)
    assert ours.solved and ours.report.valid
    assert ours.actions == plan(domain_path("joint_bar"), problem, reference).actions


@pytest.mark.parametrize("options", [{"mode": "free"}, {"mode": "grammar"}, {"temperature": 0.7}, {"num_beams": 2}])
def test_what_it_cannot_decode_is_a_clear_error(bundled, options):
    problem = domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl"
    with pytest.raises(GideonError, match="lite runtime"):
        plan(domain_path("joint_bar"), problem, bundled[0], **options)


def test_other_architectures_are_refused(tmp_path):
    folder = tmp_path / "gpt2"
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"model_type": "gpt2"}))
    with pytest.raises(ModelError, match="qwen2"):
        load_lite_model(folder)
    with pytest.raises(ModelError, match="config.json"):
        load_lite_model(tmp_path / "missing")


def test_random_weights_model_loads(tmp_path):
    """A checkpoint the tests build (not trained by us): loaded, and its shape read from its config."""
    tokenizer = build_tokenizer("byte_bpe", extra_tokens=(")\n(",))
    build_model(tokenizer, prompt_format="step").save_pretrained(tmp_path)
    tokenizer.save_pretrained(tmp_path)
    loaded = load_lite_model(tmp_path)
    assert isinstance(loaded.model, LiteQwen2) and loaded.prompt_format == "step" and len(loaded.model.layers) == 2


def test_cli_plans_without_importing_torch():
    """`gideon-cd plan` on the bundled model: actions on stdout, and neither torch nor transformers imported."""
    probe = (
        "import sys, runpy; sys.argv = ['gideon-cd', 'plan', 'joint_bar', sys.argv[1]]\n"
        "try:\n    runpy.run_module('gideon_cd.cli', run_name='__main__')\n"
        "except SystemExit as e:\n    code = e.code\n"
        "print('IMPORTED', sorted(m for m in ('torch', 'transformers') if m in sys.modules), code)\n"
    )
    problem = domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(
        [sys.executable, "-c", probe, str(problem)], capture_output=True, text=True, env=env, timeout=120
    )
    lines = done.stdout.splitlines()
    assert lines[-1] == "IMPORTED [] 0", done.stderr
    assert lines[0].startswith("(") and len(lines) > 2
    assert "solved" in done.stderr and str(default_model_dir().name) in done.stderr


def test_cli_lite_refuses_other_modes(capsys):
    from gideon_cd.cli import main

    problem = str(domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl")
    assert main(["plan", "joint_bar", problem, "--runtime", "lite", "--mode", "free"]) == 2
    assert "--runtime lite" in capsys.readouterr().err


def test_rows_decoded_together_match_each_sequence_alone(bundled):
    """Rows of different lengths in one call, then a token on some of them: each row's logits as its sequence's."""
    model = bundled[0].model
    prompts = [prompt_ids(bundled[0].tokenizer, text) for text in TEXTS]
    cache = RowsCache(len(model.layers), len(prompts), model.kv_heads, model.head_dim, 64)
    together = model.forward_rows(prompts, np.arange(len(prompts)), cache)
    for ids, logits in zip(prompts, together):
        assert np.abs(logits - model.forward(ids, model.new_cache())).max() < 1e-4
    more = model.forward_rows([[5], [7, 8]], np.array([2, 0]), cache)  # rows 2 and 0 go on; row 1 waits
    for ids, logits in zip((prompts[2] + [5], prompts[0] + [7, 8]), more):
        assert np.abs(logits - model.forward(ids, model.new_cache())).max() < 1e-4
    assert cache.lengths.tolist() == [len(prompts[0]) + 2, len(prompts[1]), len(prompts[2]) + 1]


def fed_tokens(model) -> list[int]:
    """Counts the tokens ``model``'s forward passes read (one entry a call), from now on."""
    counts: list[int] = []
    forward, forward_rows = model.forward, model.forward_rows

    def one(ids, cache):
        counts.append(len(ids))
        return forward(ids, cache)

    def rows(new, which, cache):
        counts.append(sum(len(ids) for ids in new))
        return forward_rows(new, which, cache)

    model.forward, model.forward_rows = one, rows
    return counts


@pytest.mark.parametrize("names", [("joint_bar",), pytest.param(None, marks=pytest.mark.slow)])
def test_plan_many_rows_plan_as_one_by_one_and_read_only_what_changed(names, monkeypatch):
    """plan_many and plan() alone on the lite runtime: every example's actions, status, text and tokens as when
    each step's prompt is read whole, while each plan's step prompts re-read only what they do not share with
    the step before (plan_many's rows in their cache rows, plan()'s steps in the plan's PromptCache)."""
    lite = load_lite_model(None)  # its own copy: its forward passes are counted
    tasks = [load_task(domain_path(n), p) for n in names or bundled_domains() for p in _examples(n)]
    options = {"any_domain": True, "max_steps": 40 if names else 4}
    fed = fed_tokens(lite.model)
    alone = [plan(task, None, lite, "state", **options) for task in tasks]
    alone_fed, start = sum(fed), len(fed)
    together = plan_many(tasks, lite, "state", batch_size=3, **options)
    together_fed, start = sum(fed[start:]), len(fed)
    with monkeypatch.context() as patch:
        patch.setattr("gideon_cd.lm.planning.is_lite", lambda loaded: False)  # no cache kept: prompts read whole
        whole = [plan(task, None, lite, "state", **options) for task in tasks]
    whole_fed = sum(fed[start:])
    for full, one, many in zip(whole, alone, together, strict=True):
        for result in (one, many):
            assert (result.actions, result.status, result.text) == (
                full.actions,
                full.status,
                full.text,
            )
            assert result.tokens_generated == full.tokens_generated and result.report == full.report
    assert names is None or all(r.solved for r in together)
    assert together_fed < 0.9 * whole_fed
    assert alone_fed < 0.9 * whole_fed


def test_plan_many_on_the_lite_runtime_refuses_what_it_cannot_decode():
    tasks = [load_task(domain_path("joint_bar"), p) for p in _examples("joint_bar")]
    with pytest.raises(GideonError, match="lite runtime"):
        plan_many(tasks, load_lite_model(None), "free")


def _examples(name: str) -> list[Path]:
    return sorted((Path(domains_dir()) / name / "examples").glob("*.pddl"))
