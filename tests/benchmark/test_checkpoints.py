"""``--model`` values as model specs: folders, hub ids, checkpoint folders, their labels and training steps."""

from __future__ import annotations

from pathlib import Path

import pytest

from gideon_cd.benchmark.checkpoints import ModelSpec, expand_models, training_step
from gideon_cd.errors import GideonError


def model_folder(path: Path) -> Path:
    path.mkdir(parents=True)
    (path / "config.json").write_text("{}")
    return path


def test_training_step_from_the_folder_name_else_the_trainer_state(tmp_path):
    assert training_step(tmp_path / "checkpoint-120") == 120
    named = model_folder(tmp_path / "checkpoint-7")
    (named / "trainer_state.json").write_text('{"global_step": 99}')
    assert training_step(named) == 7  # the name wins
    final = model_folder(tmp_path / "final")
    assert training_step(final) is None
    for text, step in (('{"global_step": 42}', 42), ('{"global_step": "42"}', None), ("[1]", None), ("{", None)):
        (final / "trainer_state.json").write_text(text)
        assert training_step(final) == step, text


def test_a_folder_of_checkpoints_stands_for_all_of_them_in_step_order(tmp_path):
    run = tmp_path / "run"
    for step in (100, 9, 30):
        model_folder(run / f"checkpoint-{step}")
    (run / "checkpoint-x").mkdir()  # not a checkpoint
    (run / "logs").mkdir()
    specs = expand_models([str(run)])
    assert [(s.label, s.train_step) for s in specs] == [
        ("checkpoint-9", 9),
        ("checkpoint-30", 30),
        ("checkpoint-100", 100),
    ]
    assert [Path(s.source) for s in specs] == [run / "checkpoint-9", run / "checkpoint-30", run / "checkpoint-100"]


def test_labels_take_parent_folders_until_they_differ(tmp_path):
    a = model_folder(tmp_path / "x" / "one" / "final")
    b = model_folder(tmp_path / "y" / "one" / "final")
    c = model_folder(tmp_path / "solo")
    assert [s.label for s in expand_models([str(a), str(b)])] == ["x/one/final", "y/one/final"]
    assert [s.label for s in expand_models([str(c)])] == ["solo"]
    hub = expand_models(["org/model", str(c)])
    assert hub[0] == ModelSpec("org/model", "org/model", None)  # not on disk: a hub id, kept as given


def test_a_folder_that_is_neither_model_nor_checkpoints_is_refused(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(GideonError) as err:
        expand_models([str(tmp_path / "empty")])
    assert err.value.file == str(tmp_path / "empty") and "checkpoint-N" in str(err.value)


def test_the_same_model_twice_is_refused(tmp_path):
    model = model_folder(tmp_path / "m")
    with pytest.raises(GideonError, match="the same model is given twice"):
        expand_models([str(model), str(model)])


def test_no_value_is_the_bundled_model():
    assert expand_models([]) == expand_models(None) == [ModelSpec(None, "default", None)]
