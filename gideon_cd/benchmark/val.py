"""A second opinion from VAL (KCL's plan validator) when its ``Validate`` executable is on PATH.

VAL is run on the record's own domain and problem text and on the canonical
plan text; its verdict is read from what it prints (its exit status differs
between versions): ``Plan valid`` accepts, ``Plan invalid`` / ``Plan failed`` /
``Goal not satisfied`` / ``Bad plan`` reject, anything else is no verdict.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

VALIDATE = "Validate"

_REJECT = ("plan invalid", "plan failed", "goal not satisfied", "bad plan", "failed plans")


@dataclass(frozen=True)
class ValVerdict:
    """VAL's answer: ``valid`` is ``None`` when its output could not be read as a verdict."""

    valid: bool | None
    message: str


def find_validate() -> str | None:
    """The path of VAL's ``Validate`` on PATH, or ``None``."""
    return shutil.which(VALIDATE)


def parse_val_output(output: str) -> ValVerdict:
    """Read VAL's verdict from its standard output and error."""
    lowered = output.lower()
    lines = [line.strip() for line in output.splitlines() if line.strip()]
    if any(word in lowered for word in _REJECT):
        reason = next((line for line in lines if any(w in line.lower() for w in _REJECT[:4])), "rejected")
        return ValVerdict(False, reason)
    if re.search(r"\bplan valid\b", lowered):
        return ValVerdict(True, "Plan valid")
    return ValVerdict(None, "no verdict in VAL's output: " + (lines[-1] if lines else "(empty)"))


def run_val(executable: str, domain_text: str, problem_text: str, plan_text: str, timeout: float = 60.0) -> ValVerdict:
    """Validate ``plan_text`` with VAL; an error or a timeout of VAL itself is no verdict."""
    with tempfile.TemporaryDirectory(prefix="gideon-val-") as tmp:
        folder = Path(tmp)
        paths = []
        for name, text in (("domain.pddl", domain_text), ("problem.pddl", problem_text), ("plan.txt", plan_text)):
            (folder / name).write_text(text, encoding="utf-8")
            paths.append(str(folder / name))
        try:
            done = subprocess.run(
                [executable, *paths], capture_output=True, text=True, timeout=timeout, cwd=folder, check=False
            )
        except subprocess.TimeoutExpired:
            return ValVerdict(None, f"VAL did not answer within {timeout:g} s")
        except OSError as exc:
            return ValVerdict(None, f"VAL could not run: {exc}")
    return parse_val_output(done.stdout + "\n" + done.stderr)
