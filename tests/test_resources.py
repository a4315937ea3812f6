"""Where the package's data lives: bundled domains by name, configs, grammars, the default model."""

from __future__ import annotations

from pathlib import Path

from gideon_cd.resources import (
    bundled_domains,
    default_model_dir,
    domain_file,
    domain_path,
    domains_dir,
    dpgc_dir,
    grammar_path,
)


def test_every_bundled_domain_has_a_domain_file_examples_and_a_config():
    names = bundled_domains()
    assert {"blocksworld", "joint_bar", "joint_bar_25"} <= set(names) and names == sorted(names)
    for name in names:
        assert domain_path(name) == domains_dir() / name / "domain.pddl" and domain_path(name).is_file()
        assert list((domains_dir() / name / "examples").glob("*.pddl")), name
        assert (dpgc_dir() / f"{name}.json").is_file(), name


def test_a_domain_is_a_path_or_the_name_of_a_bundled_one(tmp_path, monkeypatch):
    assert domain_file("blocksworld") == domain_path("blocksworld")
    mine = tmp_path / "d.pddl"
    assert domain_file(mine) == mine and domain_file(str(mine)) == mine  # a path, even one not there yet
    assert domain_file("no_such_domain") == Path("no_such_domain")  # as given: its reader says it is missing
    monkeypatch.chdir(tmp_path)
    (tmp_path / "blocksworld").write_text("mine")  # a file of that name here is the user's, not the bundled one
    assert domain_file("blocksworld").resolve() == (tmp_path / "blocksworld").resolve()


def test_the_default_model_and_the_grammars_are_there():
    assert (default_model_dir() / "config.json").is_file()
    assert grammar_path("plan.lark").is_file() and grammar_path("plan.lark").parent.name == "grammars"
