"""The ``gideon-cd`` entry point: help, exit codes by kind of failure, one-line warnings, lazy command imports.

Each command's own behaviour is checked in ``tests/commands/``; exit 3 for a crash is checked with
a real one in ``tests/commands/test_plan.py``.
"""

from __future__ import annotations

import subprocess
import sys
import warnings

import pytest

import gideon_cd.commands.validate as validate_command
from gideon_cd.cli import COMMANDS, main
from gideon_cd.errors import GideonError


def test_no_command_prints_the_help_and_exits_2(capsys):
    assert main([]) == 2
    out = capsys.readouterr().out
    assert out.startswith("usage: gideon-cd")
    for name in COMMANDS:
        assert name in out


@pytest.mark.parametrize(
    "raised, code, err",
    [
        (GideonError("no such plan", file="p.plan", line=4), 2, "error: p.plan:4: no such plan\n"),
        (KeyboardInterrupt(), 130, "interrupted\n"),
        (BrokenPipeError(), 0, ""),  # `gideon-cd plan ... | head -1`: the reader left, nothing went wrong
    ],
)
def test_each_kind_of_ending_has_its_exit_code(monkeypatch, capsys, raised, code, err):
    def run(args):
        raise raised

    monkeypatch.setattr(validate_command, "run", run)
    assert main(["validate", "d.pddl", "p.pddl", "x.plan"]) == code
    assert capsys.readouterr().err == err


def test_a_warning_is_one_line_on_stderr(monkeypatch, capsys):
    def run(args):
        warnings.warn("the plan file has no final newline", UserWarning, stacklevel=1)
        return 1

    monkeypatch.setattr(validate_command, "run", run)
    before = warnings.showwarning
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            assert main(["validate", "d.pddl", "p.pddl", "x.plan"]) == 1
    finally:
        warnings.showwarning = before
    assert capsys.readouterr().err == "warning: the plan file has no final newline\n"


def test_a_command_named_first_imports_no_other_command():
    probe = (
        "import sys\n"
        "from gideon_cd.cli import build_parser\n"
        "build_parser('validate')\n"
        "print(' '.join(sorted(m for m in sys.modules if m.startswith('gideon_cd.commands.'))))\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=60)
    assert done.stdout.split() == ["gideon_cd.commands.validate"]
