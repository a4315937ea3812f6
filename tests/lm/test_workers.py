"""plan_many(..., workers=N): real worker processes give the plans, errors and cancellations of one process."""

from __future__ import annotations

import os
import threading

import pytest

from gideon_cd.errors import GideonError, InternalError
from gideon_cd.lm.batch import plan_many, stream_plan_many
from gideon_cd.lm.lite import load_lite_model
from gideon_cd.lm.planning import PlannedStep, PlanResult
from gideon_cd.resources import domain_path, domains_dir
from tests.lm.test_batch import example_tasks, same_plan

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def lite():
    return load_lite_model(None)  # the bundled model on the numpy runtime: a worker starts in well under a second


def test_workers_plan_what_one_process_plans_in_input_order(lite):
    examples = domains_dir() / "joint_bar" / "examples"
    problems = example_tasks(("joint_bar", "joint_bar_25")) + [
        (domain_path("joint_bar"), examples / "problem_00002.pddl")  # a file pair beside loaded tasks
    ]
    alone = plan_many(problems, lite, batch_size=2, max_steps=20)
    for workers in (2, 3):
        together = plan_many(problems, lite, batch_size=2, max_steps=20, workers=workers)
        assert len(together) == len(alone)
        for one, many in zip(alone, together):
            same_plan(one, many)
    assert plan_many([], lite, workers=2) == []


def test_each_problems_events_come_in_order(lite):
    tasks = example_tasks(("joint_bar",))
    events = list(stream_plan_many(tasks, lite, batch_size=1, max_steps=5, workers=2))
    for index in range(len(tasks)):
        items = [item for i, item in events if i == index]
        assert all(isinstance(s, PlannedStep) for s in items[:-1]) and isinstance(items[-1], PlanResult)
        assert [s.action for s in items[:-1]] == items[-1].actions


def test_a_bad_problem_raises_with_its_location_or_takes_its_place(lite, tmp_path):
    broken = tmp_path / "broken.pddl"
    broken.write_text("(define (problem")
    good = (domain_path("joint_bar"), domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl")
    bad = (domain_path("joint_bar"), broken)
    with pytest.raises(GideonError) as raised:
        plan_many([good, bad, good], lite, max_steps=2, workers=2)
    assert raised.value.file == str(broken)
    results = plan_many([good, bad, good], lite, max_steps=2, workers=2, return_exceptions=True)
    assert isinstance(results[1], GideonError) and results[1].file == str(broken)
    assert results[0].actions == results[2].actions and results[0].solved  # the fallback search ends the 2-step walk
    with pytest.raises(GideonError, match="workers"):
        plan_many([good], lite, workers=0)


def test_the_stop_event_reaches_every_worker(lite):
    event = threading.Event()
    event.set()
    results = plan_many(example_tasks(("joint_bar",)), lite, max_steps=50, stop_event=event, workers=2)
    assert {r.status for r in results} == {"cancelled"}


def test_a_model_that_cannot_be_sent_is_refused_before_any_worker_starts():
    with pytest.raises(GideonError, match="folder or hub id"):
        plan_many(example_tasks(("joint_bar",)), threading.Lock(), workers=2)


class _ExitsWhenLoaded:
    """A 'model' whose unpickling ends the worker process at once, as a crash would."""

    def __reduce__(self):
        return (os._exit, (3,))


def test_a_worker_that_dies_is_an_internal_error():
    problems = example_tasks(("joint_bar",))
    with pytest.raises(InternalError, match="exited with code 3"):
        plan_many(problems, _ExitsWhenLoaded(), workers=2)


@pytest.mark.slow
def test_a_torch_model_in_memory_is_sent_to_the_workers():
    from tests.helpers.tiny_models import build_model, tiny

    tokenizer = tiny("byte_bpe")[1]
    stepwise = build_model(tokenizer, seed=1, prompt_format="step"), tokenizer
    tasks = example_tasks(("joint_bar", "gripper", "ferry"))
    alone = plan_many(tasks, stepwise, "grammar", batch_size=2, max_steps=3)
    for one, many in zip(alone, plan_many(tasks, stepwise, "grammar", batch_size=2, max_steps=3, workers=2)):
        same_plan(one, many)
