"""The state processor's docstring example runs as written."""

from __future__ import annotations

import doctest

import pytest

from gideon_cd.decoding import state


@pytest.mark.usefixtures("one_torch_thread")
def test_processor_docstring_example_runs():
    finder = doctest.DocTestFinder(recurse=False)
    (example,) = finder.find(state.StateConstraintProcessor, "StateConstraintProcessor", globs=vars(state).copy())
    assert example.examples, "the docstring lost its example"
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    runner.run(example)
    assert runner.summarize(verbose=False).failed == 0
