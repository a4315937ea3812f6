"""The decoding modes: their names, the one check of a mode's name, and the logits processors each adds."""

from __future__ import annotations

import pytest

from gideon_cd.decoding.modes import DEFAULT_MODE, MODES, Mode, check_mode, make_processors
from gideon_cd.decoding.state import StateConstraintProcessor
from gideon_cd.errors import GideonError
from gideon_cd.lm.loading import load_model
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import load_task
from gideon_cd.resources import domain_path
from tests.helpers.tiny_models import tiny


@pytest.fixture(scope="module")
def loaded():
    return load_model(tiny("char"))


@pytest.fixture(scope="module")
def sim():
    domain = domain_path("blocksworld")
    return Simulator(load_task(domain, domain.parent / "examples" / "problem_00001.pddl"))


def test_modes_from_no_constraint_to_the_full_one_are_their_own_names():
    assert MODES == ("free", "grammar", "state", "search") and DEFAULT_MODE == "state"
    assert check_mode("grammar") is Mode.GRAMMAR and f"{Mode.STATE}" == "state"


def test_an_unknown_mode_is_one_line_naming_the_choices():
    with pytest.raises(GideonError) as err:
        check_mode("beam")
    assert str(err.value) == "unknown decoding mode 'beam'; choose one of free, grammar, state, search"


def test_each_mode_adds_its_processors(loaded, sim):
    assert make_processors("free", loaded, sim) == []
    (grammar,) = make_processors("grammar", loaded, sim)
    assert not isinstance(grammar, StateConstraintProcessor)
    (state,) = make_processors(Mode.STATE, loaded, sim, max_steps=7)
    assert isinstance(state, StateConstraintProcessor)
    with pytest.raises(GideonError, match="search mode does not decode"):
        make_processors("search", loaded, sim)
    with pytest.raises(GideonError, match="unknown decoding mode"):
        make_processors("beam", loaded, sim)
