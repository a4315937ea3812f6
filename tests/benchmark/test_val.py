"""The VAL adapter: what VAL prints read as a verdict, and ``run_val`` driving a real executable.

VAL itself is not installed here, so the executables are small shell scripts that answer as
VAL's ``Validate`` does; what is checked is the adapter: the files it hands over, the verdict
it reads, and that a VAL that hangs or cannot start gives no verdict rather than an error.
"""

from __future__ import annotations

import stat

import pytest

from gideon_cd.benchmark.val import ValVerdict, parse_val_output, run_val


def script(tmp_path, body: str):
    path = tmp_path / "Validate"
    path.write_text("#!/bin/sh\n" + body)
    path.chmod(path.stat().st_mode | stat.S_IEXEC)
    return str(path)


@pytest.mark.parametrize(
    "output, verdict",
    [
        ("Checking plan: p\nPlan executed successfully - checking goal\nPlan valid\n", ValVerdict(True, "Plan valid")),
        ("Bad plan description!\n", ValVerdict(False, "Bad plan description!")),
        ("Plan Repair Advice:\n(pick a) has an unsatisfied precondition\nFailed plans:\n p\n", None),
        ("", ValVerdict(None, "no verdict in VAL's output: (empty)")),
        ("Errors: 2, warnings: 0\n", ValVerdict(None, "no verdict in VAL's output: Errors: 2, warnings: 0")),
        ("Plan validation complete\n", ValVerdict(None, "no verdict in VAL's output: Plan validation complete")),
    ],
)
def test_verdicts_read_from_vals_output(output, verdict):
    got = parse_val_output(output)
    if verdict is None:  # a rejection without one of the first four phrases: a generic reason
        assert got == ValVerdict(False, "rejected")
    else:
        assert got == verdict


def test_a_rejection_wins_over_a_plan_valid_line():
    assert parse_val_output("Plan valid\nGoal not satisfied\n").valid is False


def test_run_val_hands_over_domain_problem_and_plan_files(tmp_path):
    # Accepts only when the three files hold the texts given, in that order.
    exe = script(
        tmp_path,
        'grep -q "(define (domain d))" "$1" && grep -q "(define (problem p))" "$2" && grep -q "(go a b)" "$3" '
        '&& echo "Plan valid" || echo "Plan invalid"\n',
    )
    assert run_val(exe, "(define (domain d))", "(define (problem p))", "(go a b)\n") == ValVerdict(True, "Plan valid")
    assert run_val(exe, "(define (domain d))", "(define (problem p))", "(stay)\n").valid is False


def test_a_verdict_on_stderr_counts_and_the_temporary_files_are_removed(tmp_path):
    exe = script(tmp_path, 'dirname "$1" > "' + str(tmp_path / "where") + '"\necho "Goal not satisfied" >&2\n')
    assert run_val(exe, "d", "p", "") == ValVerdict(False, "Goal not satisfied")
    folder = (tmp_path / "where").read_text().strip()
    assert "gideon-val-" in folder and not (tmp_path / folder).exists()


def test_a_val_that_hangs_or_cannot_run_gives_no_verdict(tmp_path):
    hangs = script(tmp_path, "exec sleep 30\n")
    assert run_val(hangs, "d", "p", "", timeout=0.3) == ValVerdict(None, "VAL did not answer within 0.3 s")
    missing = run_val(str(tmp_path / "no-such-Validate"), "d", "p", "")
    assert missing.valid is None and missing.message.startswith("VAL could not run: ")
