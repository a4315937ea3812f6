"""The thread count of the commands that own their process: ``--threads``, else ``$OMP_NUM_THREADS``, else 1."""

from __future__ import annotations

import argparse

import pytest

from gideon_cd.commands.threads import (
    DEFAULT_THREADS,
    add_threads_option,
    chosen_threads,
    use_blas_threads,
    use_torch_threads,
)
from gideon_cd.errors import GideonError


@pytest.mark.parametrize(
    "requested, env, expected",
    [
        (3, "8", 3),  # the option wins
        (None, "4", 4),
        (None, " 2 ", 2),
        (None, "", DEFAULT_THREADS),
        (None, "0", DEFAULT_THREADS),  # not a thread count: ignored
        (None, "four", DEFAULT_THREADS),
        (None, None, DEFAULT_THREADS),
    ],
)
def test_the_option_then_the_environment_then_one(monkeypatch, requested, env, expected):
    if env is None:
        monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    else:
        monkeypatch.setenv("OMP_NUM_THREADS", env)
    assert chosen_threads(requested) == expected


@pytest.mark.parametrize("requested", [0, -2])
def test_fewer_than_one_thread_is_bad_input(requested):
    with pytest.raises(GideonError, match=f"--threads must be >= 1, got {requested}"):
        chosen_threads(requested)


def test_the_option_parses_to_an_int_or_none():
    parser = argparse.ArgumentParser()
    add_threads_option(parser)
    assert parser.parse_args([]).threads is None and parser.parse_args(["--threads", "2"]).threads == 2


def test_torch_gets_the_chosen_count(monkeypatch):
    import torch

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    before = torch.get_num_threads()
    try:
        assert use_torch_threads(2) == 2 and torch.get_num_threads() == 2
        assert use_torch_threads(None) == 1 and torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_blas_threads_keep_a_value_already_in_the_environment(monkeypatch):
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    assert use_blas_threads(3) == 3
    import os

    assert os.environ["OPENBLAS_NUM_THREADS"] == "3"
    assert use_blas_threads(5) == 5 and os.environ["OPENBLAS_NUM_THREADS"] == "3"  # set once, before numpy loads
