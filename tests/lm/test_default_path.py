"""The default path: plan() and plan_many() with a model folder (or none) run on the lite runtime where it gives
transformers' tokens, and on transformers for what needs it; plan_many's default workers fit the machine."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from gideon_cd.data.generator import generate_problems
from gideon_cd.errors import GideonError, InternalError
from gideon_cd.lm import workers
from gideon_cd.lm.batch import plan_many
from gideon_cd.lm.blas import one_blas_thread
from gideon_cd.lm.lite import load_lite_model
from gideon_cd.lm.loading import is_lite, load_model, planning_model, release_model, runs_on_lite
from gideon_cd.lm.options import PlanOptions
from gideon_cd.lm.planning import plan
from gideon_cd.lm.workers import MAX_DEFAULT_WORKERS, PROBLEMS_PER_WORKER, default_workers, usable_cores
from gideon_cd.pddl.task import parse_task
from gideon_cd.resources import domain_path, dpgc_dir
from tests.helpers.tiny_models import build_model, build_tokenizer, save_tiny

EXAMPLES = sorted((domain_path("joint_bar").parent / "examples").glob("*.pddl"))


@pytest.fixture(scope="module")
def float32_dir(tmp_path_factory) -> Path:
    return save_tiny(tmp_path_factory.mktemp("tiny32") / "model", prompt_format="compact")


@pytest.fixture(scope="module")
def bfloat16_dir(tmp_path_factory) -> Path:
    """A Qwen2 the lite runtime can read but computes in float32, where transformers computes in bfloat16."""
    import torch

    tokenizer = build_tokenizer("byte_bpe", extra_tokens=(")\n(",))
    folder = tmp_path_factory.mktemp("tiny16") / "model"
    build_model(tokenizer, seed=1).to(torch.bfloat16).save_pretrained(folder)
    tokenizer.save_pretrained(folder)
    return folder


def joint_bar_tasks(count: int) -> list:
    domain = domain_path("joint_bar")
    text = domain.read_text()
    return [parse_task(text, g.text) for g in generate_problems(domain, dpgc_dir() / "joint_bar.json", count, seed=35)]


def test_default_plan_runs_the_bundled_model_on_lite_with_transformers_plans():
    """plan(domain, problem) with no model: the bundled model on the lite runtime, the plans transformers gives."""
    assert is_lite(planning_model(None, "state")) and is_lite(planning_model(None, "search"))
    reference = load_model(None, device="cpu")
    for problem in EXAMPLES:
        ours, theirs = plan(domain_path("joint_bar"), problem), plan(domain_path("joint_bar"), problem, reference)
        assert ours.solved and (ours.actions, ours.status, ours.text) == (theirs.actions, theirs.status, theirs.text)
        assert ours.tokens_generated == theirs.tokens_generated


def test_the_default_lite_model_is_kept_and_released():
    first = planning_model(None, "state")
    assert planning_model(None, "search") is first  # loaded once for both modes
    release_model()
    assert planning_model(None, "state") is not first


def test_a_fresh_process_plans_by_default_without_importing_torch():
    code = (
        "import sys, gideon_cd\n"
        f"r = gideon_cd.plan({str(domain_path('joint_bar'))!r}, {str(EXAMPLES[0])!r})\n"
        "print(r.status, 'torch' in sys.modules, 'transformers' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert done.stdout.split() == ["solved", "False", "False"]


@pytest.mark.parametrize(
    ("mode", "options", "device"),
    [
        ("state", PlanOptions(temperature=0.7), None),
        ("state", PlanOptions(generate={"num_beams": 2}), None),
        ("free", PlanOptions(), None),
        ("grammar", PlanOptions(), None),
        ("search", PlanOptions(temperature=0.5), None),
        ("state", PlanOptions(), "cuda"),
    ],
)
def test_what_lite_cannot_give_goes_to_transformers(mode, options, device):
    assert not runs_on_lite(None, mode, options, device=device)
    if device is None:  # no GPU here to load onto
        loaded = planning_model(None, mode, options)
        assert not is_lite(loaded) and hasattr(loaded.model, "generate")


def test_default_plan_samples_and_searches_beams_with_transformers():
    """Sampling and beams plan (the lite runtime would refuse them): they went to transformers."""
    domain, problem = domain_path("joint_bar"), EXAMPLES[0]
    assert plan(domain, problem, temperature=0.8, max_steps=60).report.failure is None  # state mode: executable
    assert plan(domain, problem, num_beams=2, max_steps=60).report.failure is None


def test_the_checkpoint_decides_auto(float32_dir, bfloat16_dir, tmp_path):
    assert runs_on_lite(float32_dir, "state") and is_lite(planning_model(str(float32_dir), "state"))
    assert not runs_on_lite(bfloat16_dir, "state")  # float32 on lite, bfloat16 on transformers: other tokens
    assert not is_lite(planning_model(bfloat16_dir, "state"))
    assert not runs_on_lite("someone/hub-model", "state")  # a hub id: transformers downloads it
    assert not runs_on_lite(tmp_path, "state")  # no checkpoint at all: load_model says what is missing


def test_an_explicit_runtime_choice_stays(float32_dir, bfloat16_dir):
    assert is_lite(planning_model(bfloat16_dir, "state", runtime="lite"))  # asked for: lite, in float32
    assert not is_lite(planning_model(float32_dir, "state", runtime="torch"))
    lite = load_lite_model(float32_dir)
    assert planning_model(lite, "state", runtime="torch") is lite  # a loaded model runs where it was loaded
    torch_model = load_model(float32_dir, device="cpu")
    assert planning_model(torch_model, "state") is torch_model
    with pytest.raises(GideonError, match="greedily"):
        planning_model(float32_dir, "state", PlanOptions(temperature=0.5), runtime="lite")
    with pytest.raises(GideonError, match="runtime must be one of"):
        planning_model(float32_dir, "state", runtime="numpy")


def test_default_workers_fit_the_machine_and_the_request():
    cores = usable_cores()
    assert cores == len(os.sched_getaffinity(0))
    many = [object()] * (PROBLEMS_PER_WORKER * 100)
    assert default_workers(many, None, "state", PlanOptions()) == min(cores, MAX_DEFAULT_WORKERS)
    assert default_workers(iter(many), None, "state", PlanOptions()) == min(cores, MAX_DEFAULT_WORKERS)
    assert default_workers(many[: PROBLEMS_PER_WORKER * 2 - 1], None, "state", PlanOptions()) == 1
    assert default_workers(many, None, "state", PlanOptions(temperature=0.5)) == 1  # transformers: one process
    assert default_workers(many, load_lite_model(), "state", PlanOptions()) == 1  # the caller's object stays here


def test_default_plan_many_of_a_few_problems_plans_as_the_serial_loop_in_this_process():
    tasks = joint_bar_tasks(3)
    assert default_workers(tasks, None, "state", PlanOptions()) == 1
    serial = [plan(task) for task in tasks]
    assert [(r.actions, r.status, r.text) for r in plan_many(tasks)] == [(r.actions, r.status, r.text) for r in serial]


@pytest.mark.slow
def test_default_plan_many_plans_as_the_serial_loop(monkeypatch):
    # two workers' worth, where there are two cores; fewer problems a worker than the product's
    # threshold (tested above) so that the serial reference stays a few seconds
    monkeypatch.setattr(workers, "PROBLEMS_PER_WORKER", 3)
    tasks = joint_bar_tasks(2 * 3)
    assert default_workers(tasks, None, "state", PlanOptions()) == min(2, usable_cores())
    serial = [plan(task) for task in tasks]
    together = plan_many(tasks)
    assert [(r.actions, r.status, r.text) for r in together] == [(r.actions, r.status, r.text) for r in serial]


def test_one_blas_thread_limits_only_while_inside():
    """In a process whose environment chooses no thread count: one OpenBLAS thread inside, the old count after."""
    code = (
        "from gideon_cd.lm.blas import _openblas, one_blas_thread\n"
        "api = _openblas()\n"
        "if api is None: print('none'); raise SystemExit\n"
        "before = api[1]()\n"
        "with one_blas_thread():\n"
        "    with one_blas_thread():\n"
        "        inside = api[1]()\n"
        "    still = api[1]()\n"
        "print(before, inside, still, api[1]())\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    if done.stdout.split() == ["none"]:
        pytest.skip("numpy here is not built with OpenBLAS")
    before, inside, still, after = map(int, done.stdout.split())
    assert (inside, still, after) == (1, 1, before)
    with one_blas_thread():  # here the environment chose (tests/conftest.py): nothing to change, nothing raised
        pass


def _refuse_to_load():
    raise AttributeError("Can't get attribute 'Renamed' on <module 'gideon_cd.lm.results'>")


class _ProblemThatCannotBeRead:
    """A problem the parent can send but a worker process cannot rebuild (as a class one side lacks)."""

    def __reduce__(self):
        return (_refuse_to_load, ())


def test_a_problem_a_worker_cannot_read_is_an_internal_error_not_a_hang():
    tasks = joint_bar_tasks(1)
    with pytest.raises(InternalError, match="cannot read the problem"):
        plan_many([tasks[0], _ProblemThatCannotBeRead(), tasks[0]], max_steps=5, workers=2)
