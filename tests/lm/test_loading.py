"""load_model(): what a model directory says about itself, the bounded cache, one-line errors."""

from __future__ import annotations

import gc
import shutil
import weakref

import pytest

from gideon_cd.errors import ModelError
from gideon_cd.lm.loading import MODEL_CACHE_SIZE, LoadedModel, load_model, release_model
from tests.helpers.tiny_models import save_tiny, tiny


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    return save_tiny(tmp_path_factory.mktemp("tiny") / "model", prompt_format="compact")


def test_load_model_from_directory_reads_format_and_caches(model_dir):
    loaded = load_model(str(model_dir))
    assert isinstance(loaded, LoadedModel) and loaded.prompt_format == "compact" and loaded.device == "cpu"
    assert load_model(model_dir) is loaded  # cached per path
    assert load_model(loaded) is loaded
    pair = load_model(tiny("char"))
    assert pair.prompt_format == "compact" and pair.tokenizer.pad_token_id is not None


def test_loading_checkpoints_in_sequence_keeps_at_most_the_bound_alive(model_dir, tmp_path):
    """A benchmark over a folder of checkpoints: each is loaded, used and dropped; the cache must not keep them."""
    folders = [tmp_path / f"checkpoint-{i}" for i in range(3)]
    for folder in folders:
        shutil.copytree(model_dir, folder)
    alive: list[weakref.ref] = []
    for folder in folders:
        loaded = load_model(folder, device="cpu")  # the one it evicts is collected before this one loads
        alive.append(weakref.ref(loaded.model))
        del loaded
        assert sum(ref() is not None for ref in alive) <= MODEL_CACHE_SIZE
    assert load_model(folders[-1], device="cpu").model is alive[-1]()  # the last one is still cached
    release_model(load_model(folders[-1], device="cpu"))
    gc.collect()
    assert all(ref() is None for ref in alive)  # released: nothing of them is left


def test_load_model_errors_are_one_line(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    for bad, match in [
        (str(tmp_path), "no config.json"),
        (str(tmp_path / "missing"), "not found"),
        ("someone/not-cached-model", "unreachable"),
        (42, "cannot use int"),
    ]:
        with pytest.raises(ModelError, match=match) as info:
            load_model(bad)
        assert "\n" not in str(info.value)


def test_loading_never_changes_the_callers_tokenizer():
    """A tokenizer without a pad token stays so: plan() passes EOS as pad_token_id to generate instead."""
    from gideon_cd.lm.planning import plan
    from gideon_cd.resources import domain_path, domains_dir
    from tests.helpers.tiny_models import build_model, build_tokenizer

    tokenizer = build_tokenizer("char", extra_tokens=(")\n(",))
    tokenizer.pad_token = None
    model = build_model(tokenizer)
    loaded = load_model((model, tokenizer))
    assert loaded.tokenizer is tokenizer and tokenizer.pad_token is None and tokenizer.pad_token_id is None
    problem = domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl"
    result = plan(domain_path("joint_bar"), problem, loaded, "state", max_steps=2, fallback=None)  # the model's steps
    assert len(result.actions) == 2 and result.report.failure is None
    assert tokenizer.pad_token is None


def test_loading_leaves_transformers_progress_bars_alone(model_dir, tmp_path):
    """Turning the loading bars off is the CLI's business (hide_loading_bars), not the library's."""
    from transformers.utils import logging as hf_logging

    was_enabled = hf_logging.is_progress_bar_enabled()
    hf_logging.enable_progress_bar()  # as a caller may have it
    try:
        load_model(shutil.copytree(model_dir, tmp_path / "fresh"), device="cpu")  # a real load, not the cache
        assert hf_logging.is_progress_bar_enabled()
    finally:
        (hf_logging.enable_progress_bar if was_enabled else hf_logging.disable_progress_bar)()
