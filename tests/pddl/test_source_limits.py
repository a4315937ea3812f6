"""Input files are read with a size limit: a device, a FIFO or an oversized file is refused at once.

Through the CLI (``gideon-cd validate``, ``plan``, ``generate``, ``solve``): exit 2, one ``error:`` line
naming the file, and an answer within seconds, never a hang or gigabytes read. The FIFO and ``/dev/zero``
run in a real ``gideon-cd`` process, under a timeout; the rest through the same ``main()`` in this one.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from gideon_cd.cli import main
from gideon_cd.errors import PDDLError, PlanSyntaxError
from gideon_cd.pddl.plan_text import read_plan
from gideon_cd.pddl.source import MAX_FILE_ENV, Source, check_input_file
from tests.helpers.paths import CORE_FIXTURES

DOMAIN = CORE_FIXTURES / "blocks.pddl"
PROBLEM = CORE_FIXTURES / "blocks-p1.pddl"
EXE = [shutil.which("gideon-cd")] if shutil.which("gideon-cd") else [sys.executable, "-m", "gideon_cd.cli"]
QUICK_S = 10.0  # a generous bound that only a read without limit (or a wait on a FIFO) passes


@dataclass
class Outcome:
    returncode: int
    stderr: str


def gideon_cd(*args: object) -> tuple[Outcome, float]:
    """Run ``gideon-cd`` with ``args`` in a process of its own; its outcome and how long it took."""
    start = time.monotonic()
    result = subprocess.run([*EXE, *map(str, args)], capture_output=True, text=True, timeout=60)
    return Outcome(result.returncode, result.stderr), time.monotonic() - start


@pytest.fixture
def cli(capsys, monkeypatch):
    """``gideon-cd``'s ``main()`` in this process, with ``env`` set: its outcome and how long it took."""

    def run(*args: object, env: dict[str, str] | None = None) -> tuple[Outcome, float]:
        for name, value in (env or {}).items():
            monkeypatch.setenv(name, value)
        capsys.readouterr()
        start = time.monotonic()
        code = main([str(a) for a in args])
        elapsed = time.monotonic() - start
        return Outcome(code, capsys.readouterr().err), elapsed

    return run


def assert_refused(result: Outcome, elapsed: float, name: object, part: str) -> None:
    """Exit 2, one ``error:`` line naming ``name`` and saying ``part``, and quickly."""
    assert result.returncode == 2, result
    assert "Traceback" not in result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1, result.stderr
    assert errors[0].startswith(f"error: {name}: ") and part in errors[0], errors[0]
    assert elapsed < QUICK_S, elapsed


@pytest.fixture
def plan(tmp_path: Path) -> Path:
    path = tmp_path / "p.plan"
    path.write_text("(pick-up a)\n")
    return path


@pytest.fixture
def fifo(tmp_path: Path) -> Path:
    path = tmp_path / "problem.pddl"
    os.mkfifo(path)
    return path


@pytest.fixture
def oversized(tmp_path: Path) -> Path:
    """A 2 MiB problem file, a long comment before a small problem: too large under a 1 MiB limit."""
    path = tmp_path / "big.pddl"
    path.write_bytes(b"; " + b"x" * (2 << 20) + b"\n(define (problem big) (:domain blocks) (:objects a - block))")
    return path


@pytest.mark.parametrize("argument", ["domain", "problem", "plan"])
def test_validate_refuses_dev_zero_at_once(argument, plan) -> None:
    files = {"domain": DOMAIN, "problem": PROBLEM, "plan": plan}
    files[argument] = Path("/dev/zero")
    result, elapsed = gideon_cd("validate", files["domain"], files["problem"], files["plan"])
    assert_refused(result, elapsed, "/dev/zero", f"{argument} path is a device, not a regular file")


def test_validate_refuses_dev_urandom_at_once(cli, plan) -> None:
    result, elapsed = cli("validate", "/dev/urandom", PROBLEM, plan)
    assert_refused(result, elapsed, "/dev/urandom", "domain path is a device")


def test_validate_refuses_a_fifo_without_waiting_for_a_writer(fifo, plan) -> None:
    result, elapsed = gideon_cd("validate", DOMAIN, fifo, plan)
    assert_refused(result, elapsed, fifo, "problem path is a FIFO (named pipe), not a regular file")


def test_validate_refuses_an_oversized_file_naming_the_limit_and_how_to_raise_it(cli, oversized, plan) -> None:
    result, elapsed = cli("validate", DOMAIN, oversized, plan, env={MAX_FILE_ENV: "1"})
    assert_refused(result, elapsed, oversized, "problem file is larger than 1 MiB, the limit on one input file")
    assert MAX_FILE_ENV in result.stderr


def test_a_raised_limit_reads_the_file(cli, oversized, plan) -> None:
    """Under a 4 MiB limit the same file is read: the problem in it has no goal, which the error says."""
    result, _ = cli("validate", DOMAIN, oversized, plan, env={MAX_FILE_ENV: "4"})
    assert result.returncode == 2 and "larger than" not in result.stderr, result.stderr
    assert result.stderr.startswith(f"error: {oversized}:"), result.stderr


@pytest.mark.parametrize("which", ["dev_zero", "fifo", "oversized"])
def test_plan_refuses_before_it_loads_a_model(cli, which, fifo, oversized) -> None:
    """``gideon-cd plan`` checks its files first: the model folder named here does not even exist."""
    path = {"dev_zero": Path("/dev/zero"), "fifo": fifo, "oversized": oversized}[which]
    part = {"dev_zero": "a device", "fifo": "a FIFO", "oversized": "larger than 1 MiB"}[which]
    result, elapsed = cli("plan", DOMAIN, path, "--model", "/nonexistent/model", env={MAX_FILE_ENV: "1"})
    assert_refused(result, elapsed, path, f"problem {'file is' if which == 'oversized' else 'path is'} {part}")


def test_library_readers_refuse_the_same_files(fifo, oversized) -> None:
    with pytest.raises(PDDLError, match="domain path is a device"):
        Source.from_file("/dev/zero", "domain")
    with pytest.raises(PDDLError, match="problem path is a FIFO"):
        Source.from_file(fifo, "problem")
    with pytest.raises(PDDLError, match="larger than 1 MiB") as info:
        Source.from_file(oversized, "problem", max_bytes=1 << 20)
    assert info.value.file == str(oversized)
    assert Source.from_file(oversized, "problem", max_bytes=4 << 20).text.endswith("(:objects a - block))")
    with pytest.raises(PlanSyntaxError, match="plan path is a device"):
        read_plan("/dev/zero")


def test_a_file_at_the_limit_is_read_and_one_byte_more_is_not(tmp_path) -> None:
    path = tmp_path / "p.pddl"
    path.write_bytes(b"x" * 100)
    check_input_file(path, "problem", max_bytes=100)
    assert len(Source.from_file(path, "problem", max_bytes=100).text) == 100
    with pytest.raises(PDDLError, match="larger than"):
        Source.from_file(path, "problem", max_bytes=99)


def test_generate_refuses_a_fifo_as_its_config(cli, fifo) -> None:
    result, elapsed = cli("generate", DOMAIN, "--dpgc", fifo, "-n", "1", "--out", fifo.parent / "out")
    assert_refused(result, elapsed, fifo, "DPGC path is a FIFO")


def test_solve_refuses_a_fifo_among_its_problems(cli, fifo) -> None:
    result, elapsed = cli("solve", DOMAIN, "--problems", fifo.parent, "--out", fifo.parent / "plans", "--quiet")
    assert_refused(result, elapsed, fifo, "problem path is a FIFO")
