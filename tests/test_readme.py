"""The README's examples run as tests, so the documentation cannot drift from the code.

Every fenced ``python`` block is executed from the repository root. Every fenced ``sh``
block is run by bash in a scratch folder that sees the repository's data folders, unless
its fence says ``sh no-run`` (installs, GPU recipes, servers, hour-long jobs): those are
still checked by ``bash -n`` and every ``gideon-cd`` command in them must parse with the
real argument parser, so a renamed flag breaks the test.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from gideon_cd.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
_FENCE = re.compile(r"^```(\w+)?([^\n]*)\n(.*?)^```\s*$", re.M | re.S)


@dataclass(frozen=True)
class Example:
    """One fenced block of the README: its language, fence words and text, and where it starts."""

    language: str
    words: tuple[str, ...]
    text: str
    line: int

    @property
    def runs(self) -> bool:
        return "no-run" not in self.words

    def __str__(self) -> str:
        return f"README.md:{self.line}"


def examples(language: str) -> list[Example]:
    text = README.read_text(encoding="utf-8")
    found = []
    for match in _FENCE.finditer(text):
        if (match.group(1) or "") == language:
            line = text.count("\n", 0, match.start()) + 1
            found.append(Example(language, tuple(match.group(2).split()), match.group(3), line))
    return found


def gideon_commands(script: str) -> list[list[str]]:
    """The argument lists of every ``gideon-cd ...`` command in a shell script (continuations joined)."""
    joined = script.replace("\\\n", " ")
    commands = []
    for line in joined.splitlines():
        for part in re.split(r"&&|\|\||;|\|", line.split(" #", 1)[0]):
            words = shlex.split(part, comments=True)
            if words and words[0] == "gideon-cd":
                commands.append(words[1:])
    return commands


def test_readme_has_examples_of_both_kinds() -> None:
    assert examples("python"), "the README shows the Python API"
    assert any(ex.runs for ex in examples("sh")), "the README has shell examples that run"


@pytest.mark.parametrize("example", examples("sh"), ids=str)
def test_shell_example_parses(example: Example) -> None:
    syntax = subprocess.run(["bash", "-n"], input=example.text, text=True, capture_output=True)
    assert syntax.returncode == 0, f"{example}: {syntax.stderr}"
    parser = build_parser()
    for args in gideon_commands(example.text):
        try:
            parser.parse_args(args)
        except SystemExit as exc:
            pytest.fail(f"{example}: `gideon-cd {shlex.join(args)}` does not parse (exit {exc.code})")


@pytest.mark.slow
@pytest.mark.parametrize("example", [ex for ex in examples("sh") if ex.runs], ids=str)
def test_shell_example_runs(example: Example, tmp_path: Path) -> None:
    for name in ("domains", "dpgc", "grammars", "gideon_cd", "bench", "tests"):
        (tmp_path / name).symlink_to(ROOT / name)
    bin_dir = Path(sys.executable).parent
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}"}
    run = subprocess.run(
        ["bash", "-euo", "pipefail", "-c", example.text],
        cwd=tmp_path,
        env=env,
        text=True,
        capture_output=True,
        timeout=300,
    )
    assert run.returncode == 0, f"{example} exited {run.returncode}:\n{run.stdout[-2000:]}\n{run.stderr[-2000:]}"


@pytest.mark.slow
@pytest.mark.parametrize("example", [ex for ex in examples("python") if ex.runs], ids=str)
def test_python_example_runs(example: Example, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)
    code = compile(example.text, str(example), "exec")
    exec(code, {"__name__": "readme_example"})
