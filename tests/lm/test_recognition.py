"""plan() on a domain the model knows under other names, and on one it does not know."""

from __future__ import annotations

import re
import threading
import time
from pathlib import Path

import pytest

from gideon_cd.cli import main
from gideon_cd.errors import TimeLimitReached, WorkCancelled
from gideon_cd.lm.loading import LoadedModel
from gideon_cd.lm.planning import plan
from gideon_cd.lm.recognition import UnknownDomainError, model_view
from gideon_cd.pddl.budget import Budget
from gideon_cd.pddl.task import load_task
from gideon_cd.resources import domain_path
from tests.helpers.paths import DPGC_FIXTURES
from tests.helpers.tiny_models import tiny

pytestmark = pytest.mark.usefixtures("one_torch_thread")

JOINT_BAR = domain_path("joint_bar")
EXAMPLE = JOINT_BAR.parent / "examples" / "problem_00001.pddl"
# Someone's copy of joint_bar: every action and predicate renamed, in upper case.
RENAMES = {
    "move-link-to-central": "centre-link",
    "take-links-to-move": "hold-pair",
    "release-links": "let-go",
    "increase_angle_first_child": "turn-up",
    "decrease_angle_first_child": "turn-down",
    "angle-before": "precedes",
    "angle_joint": "joint-at",
    "in-centre": "centred",
    "in-hand": "held",
    "link-before": "link-order",
}


def renamed_copy(folder: Path) -> tuple[Path, Path]:
    def rename(text: str) -> str:
        pattern = re.compile(r"(?<![\w-])(" + "|".join(map(re.escape, RENAMES)) + r")(?![\w-])")
        return pattern.sub(lambda m: RENAMES[m.group(1)], text).upper()

    domain, problem = folder / "copy.pddl", folder / "copy-p1.pddl"
    domain.write_text(rename(JOINT_BAR.read_text()))
    problem.write_text(rename(EXAMPLE.read_text()))
    return domain, problem


def knowing_joint_bar() -> LoadedModel:
    model, tokenizer = tiny("byte_bpe")
    return LoadedModel(model, tokenizer, "compact", "tiny", ("joint_bar", "joint_bar_25"))


def test_a_renamed_copy_is_planned_in_the_bundled_names_and_answered_in_the_users(tmp_path: Path) -> None:
    domain, problem = renamed_copy(tmp_path)
    task = load_task(domain, problem)
    view = model_view(task, knowing_joint_bar())
    assert view.renaming is not None and view.task.domain_name == "joint_bar"
    result = plan(domain, problem, knowing_joint_bar(), mode="state", max_steps=4)
    assert result.actions, "the constraint always finds an applicable action here"
    users = {a.name for a in task.actions}
    assert all(a.name in users for a in result.actions), [str(a) for a in result.actions]
    assert result.report.failure is None, "every step is executable in the user's own files"


def test_naming_a_copys_objects_honours_the_requests_budget(tmp_path: Path) -> None:
    """A renamed copy's objects are named under the budget: spent or cancelled, recognition stops with the
    request's error (the planning layer's timeout or cancelled result); with time left the view is unchanged."""
    task = load_task(*renamed_copy(tmp_path))
    with pytest.raises(TimeLimitReached, match="while naming the problem's objects"):
        model_view(task, knowing_joint_bar(), budget=Budget(deadline=time.monotonic() - 1))
    cancelled = threading.Event()
    cancelled.set()
    with pytest.raises(WorkCancelled, match="while naming the problem's objects"):
        model_view(task, knowing_joint_bar(), budget=Budget(stop_event=cancelled))
    ample = model_view(task, knowing_joint_bar(), budget=Budget.starting(time.monotonic(), 60, threading.Event()))
    unbounded = model_view(task, knowing_joint_bar())
    assert ample.task.problem_text == unbounded.task.problem_text and ample.renaming == unbounded.renaming


def test_the_bundled_domain_under_its_own_names_is_planned_as_it_is() -> None:
    task = load_task(JOINT_BAR, EXAMPLE)
    view = model_view(task, knowing_joint_bar())
    assert view.renaming is None and view.task is task


def test_an_unknown_domain_is_refused_with_what_the_model_knows() -> None:
    blocks = domain_path("blocksworld")
    task = load_task(blocks, blocks.parent / "examples" / "problem_00001.pddl")
    with pytest.raises(UnknownDomainError) as info:
        model_view(task, knowing_joint_bar())
    message = str(info.value)
    assert "joint_bar, joint_bar_25" in message and "blocksworld" in message and "--any-domain" in message
    assert "gideon-cd pipeline blocksworld" in message
    assert "--prompt-format ranked-todo --constrained-loss" in message  # the recipe README "Your own domain" measured
    assert model_view(task, knowing_joint_bar(), any_domain=True).task is task


def test_cli_exits_2_for_a_domain_the_bundled_model_does_not_know(capsys, tmp_path) -> None:
    toy = DPGC_FIXTURES / "toy_domain.pddl"  # no bundled domain
    problem = tmp_path / "toy.pddl"
    problem.write_text(
        "(define (problem p) (:domain toy) (:objects b1 - ball r1 - room)\n"
        "  (:init (adj hall r1) (at b1 hall)) (:goal (at b1 r1)))\n"
    )
    assert main(["plan", str(toy), str(problem)]) == 2
    err = capsys.readouterr().err
    known = "blocksworld, childsnack, ferry, floortile, gripper, joint_bar, joint_bar_25, logistics, miconic, rover, "
    known += "satellite, sokoban, spanner, transport"
    assert err.startswith("error: ") and f"knows the domains {known};" in err and "--any-domain" in err
