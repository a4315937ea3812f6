"""The static line of compact and step prompts: what it carries, what it leaves out, and how it grows."""

from __future__ import annotations

import json
import random
import re
from functools import cache
from pathlib import Path

import pytest

from gideon_cd.data.dpgc import scaled_sizes
from gideon_cd.data.generator import generate_problems
from gideon_cd.lm.loading import LoadedModel
from gideon_cd.lm.planning import prompt_for
from gideon_cd.lm.prompts import (
    RESPONSE_MARKER,
    build_prompt,
    covering_pairs,
    fluent_facts,
    shared_static_facts,
    static_facts,
    static_line,
)
from gideon_cd.lm.recognition import model_view
from gideon_cd.pddl.logic import conjuncts, format_atom, format_formula
from gideon_cd.pddl.matching import canonical_task, match_domain
from gideon_cd.pddl.obfuscation import random_copy
from gideon_cd.pddl.plan_text import parse_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import Task, load_task, parse_task
from gideon_cd.resources import domain_path, domains_dir, dpgc_dir

CLASSIC = ("blocksworld", "ferry", "gripper", "joint_bar", "logistics", "miconic", "spanner")


def canonical(task: Task) -> Task:
    return canonical_task(task, match_domain(task))[0]


def config(name: str, factor: int = 1) -> dict:
    """The bundled generator config of ``name`` with every ranged pool fixed at ``factor`` times its largest count."""
    return scaled_sizes(json.loads((dpgc_dir() / f"{name}.json").read_text()), factor)


@cache
def generated(name: str, n: int, seed: int, factor: int | None = None) -> tuple[Task, ...]:
    """``n`` canonical problems of a bundled domain: drawn from its config, or all at ``factor`` x its largest size."""
    domain = domain_path(name)
    source = dpgc_dir() / f"{name}.json" if factor is None else config(name, factor)
    text = domain.read_text()
    return tuple(canonical(parse_task(text, g.text)) for g in generate_problems(domain, source, n, seed=seed))


def shared(name: str) -> frozenset:
    """The constant facts a model trained on 40 generated problems of ``name`` would record."""
    return shared_static_facts(generated(name, 40, 1))


def knowing(domains: tuple[str, ...], constants: dict | None) -> LoadedModel:
    """A model's planning metadata without weights (choosing the view and the prompt needs no weights)."""
    extra = {"canonical_names": constants is not None, "constant_facts": constants}
    return LoadedModel(None, None, "step", "metadata only", domains, extra=extra)


@pytest.mark.parametrize("name", CLASSIC)
def test_a_renamed_copy_gets_the_prompt_of_the_original(name: str, tmp_path: Path) -> None:
    original = load_task(domain_path(name), domains_dir() / name / "examples" / "problem_00001.pddl")
    copy = random_copy(original, random.Random(f"prompts/{name}"))
    (tmp_path / "d.pddl").write_text(copy.domain)
    (tmp_path / "p.pddl").write_text(copy.problem)
    renamed = load_task(tmp_path / "d.pddl", tmp_path / "p.pddl")
    loaded = knowing((name,), {name: shared(name)})
    prompts = []
    for task in (original, renamed):
        view = model_view(task, loaded)
        prompts.append(prompt_for(view.task, "step", constant_facts=view.constant_facts))
    assert prompts[0] == prompts[1]
    assert prompts[0] == build_prompt(canonical(original), "step", constant_facts=shared(name))


def test_the_static_line_carries_what_differs_and_not_what_all_share() -> None:
    tasks = generated("logistics", 40, 1)
    constants = shared("logistics")
    lines = [static_line(task, constants) for task in tasks]
    assert len({tuple(line) for line in lines}) > 20, "maps differ between problems, and so do their lines"
    for task, line in zip(tasks, lines):
        assert not {format_atom(a) for a in constants} & set(line)
        cities = {format_atom(a) for a in task.init if a[0] == "in-city"} - {format_atom(a) for a in constants}
        assert cities <= set(line), "which city each location is in is problem-specific"
        assert not any(a.startswith(("(airport airport", "(city city", "(truck truck")) for a in line)
    # Cities are named after their airports (one each), so that much of the map is the same in every problem.
    assert ("in-city", "airport1", "city1") in constants
    joint_bar = generated("joint_bar", 10, 1)
    ring = shared_static_facts(joint_bar)
    assert {a for t in joint_bar for a in t.init if a[0] == "angle-before"} <= ring
    assert not any("angle-before" in fact for t in joint_bar for fact in static_line(t, ring))
    # Joints are named along the links they connect, so the chain's facts are the same in every problem.
    assert all(static_line(t, ring) == [] for t in joint_bar)


def test_a_shared_fact_a_problem_lacks_is_said_to_be_false() -> None:
    big = generated("miconic", 5, 2, factor=1)  # 8 floors: (above floor1 floor2) ... (above floor7 floor8)
    constants = shared_static_facts(big)
    small = canonical(load_task(domain_path("miconic"), domains_dir() / "miconic" / "examples" / "problem_00001.pddl"))
    line = static_line(small, constants)  # 3 floors
    assert "(not (above floor3 floor4))" in line and "(not (above floor7 floor8))" in line
    assert "(above floor1 floor2)" not in line and "(not (above floor1 floor2))" not in line


def test_miconic_above_is_reduced_to_its_n_minus_1_covering_pairs() -> None:
    for task in generated("miconic", 5, 3, factor=3):
        floors = [o for o, t in task.objects.items() if t == "floor"]
        above = {a[1:] for a in task.init if a[0] == "above"}
        assert len(above) == len(floors) * (len(floors) - 1) // 2
        kept = {a[1:] for a in static_facts(task) if a[0] == "above"}
        assert len(kept) == len(floors) - 1
        closure = set(kept)
        while more := {(x, w) for x, y in closure for z, w in closure if y == z} - closure:
            closure |= more
        assert closure == above, "the covering pairs say everything the order said"
    corridor = {("l1", "l2"), ("l2", "l3")}  # spanner's link: not transitive, kept as it is
    assert covering_pairs(corridor) is None
    assert covering_pairs({("a", "a")}) is None
    assert covering_pairs({("a", "b"), ("b", "c"), ("a", "c")}) == {("a", "b"), ("b", "c")}
    spanner = generated("spanner", 3, 1, factor=3)[0]
    assert {a for a in spanner.init if a[0] == "link"} <= set(static_facts(spanner))


@pytest.mark.parametrize("name", ["logistics", "miconic"])
def test_prompts_grow_linearly_to_three_times_the_training_size(name: str) -> None:
    constants = shared(name)

    def mean_length(factor: int) -> float:
        prompts = [build_prompt(t, "step", constant_facts=constants) for t in generated(name, 5, 4, factor=factor)]
        return sum(map(len, prompts)) / len(prompts)

    ratio = mean_length(3) / mean_length(1)
    assert 2.5 < ratio < 3.5, f"3x the objects gives {ratio:.2f}x the prompt: linear, not quadratic"
    for task in generated(name, 5, 4, factor=3):
        objects = len(task.objects)
        assert len(static_line(task, constants)) <= 3 * objects


def old_compact_prompt(task: Task, todo: list[str] | None = None) -> str:
    """The compact/step prompt as it was before static lines (a literal copy of the old template)."""
    facts = " ".join(format_atom(a) for a in fluent_facts(task, task.init))
    goal = " ".join(format_formula(g) for g in conjuncts(task.goal))
    todo_line = "" if todo is None else f"todo: {' '.join(todo)}\n"
    return f"domain: {task.domain_name}\ninit: {facts}\ngoal: {goal}\n{todo_line}{RESPONSE_MARKER}"


def test_a_model_without_constant_facts_gets_the_old_prompts_byte_for_byte() -> None:
    old_model = knowing(("joint_bar", "joint_bar_25"), None)
    for name in ("joint_bar", "joint_bar_25"):
        for problem in sorted((domains_dir() / name / "examples").glob("*.pddl")):
            task = load_task(domain_path(name), problem)
            view = model_view(task, old_model)
            assert view.constant_facts is None
            todo = Simulator(task).unmet_goals(task.init)
            step = prompt_for(view.task, "step", constant_facts=view.constant_facts)
            assert step == old_compact_prompt(task, todo)
            assert prompt_for(view.task, "compact", constant_facts=view.constant_facts) == old_compact_prompt(task)
            assert "static:" not in step


@pytest.mark.slow  # loads torch
@pytest.mark.parametrize("fmt", ["step", "compact"])
def test_plan_prompts_a_model_with_constant_facts_with_the_static_line(fmt: str, monkeypatch) -> None:
    import gideon_cd.lm.planning as planning
    import gideon_cd.lm.stepwise as stepwise
    from tests.helpers.tiny_models import tiny

    model, tokenizer = tiny("byte_bpe")
    extra = {"canonical_names": True, "constant_facts": {"logistics": shared("logistics")}}
    loaded = LoadedModel(model, tokenizer, fmt, "tiny", ("logistics",), extra=extra)
    prompts: list[str] = []
    real = planning.prompt_for

    def recording(*args, **options):
        prompts.append(real(*args, **options))
        return prompts[-1]

    for module in (planning, stepwise):  # whole-plan prompts are built in planning, step prompts in stepwise
        monkeypatch.setattr(module, "build_prompt", recording)
    task = load_task(domain_path("logistics"), domains_dir() / "logistics" / "examples" / "problem_00001.pddl")
    result = planning.plan(task, None, loaded, "state", max_steps=2, max_new_tokens=40)
    assert result.report.failure is None
    assert prompts and all("\nstatic: (in-city " in p for p in prompts)
    assert prompts[0] == build_prompt(canonical(task), fmt, constant_facts=shared("logistics"))


@pytest.mark.parametrize("name", ["joint_bar", "ferry", "miconic"])
def test_the_helpful_line_lists_applicable_actions_that_lead_to_the_goal(name: str) -> None:
    """``helpful``: the step prompt and one more line; always taking its first action (state mode's loop
    avoidance, no model) solves these domains' examples, so the line carries the way, not only what applies."""
    for problem in sorted((domains_dir() / name / "examples").glob("*.pddl")):
        task = load_task(domain_path(name), problem)
        sim = Simulator(task)
        state, seen = sim.initial_state, {sim.initial_state}
        for _ in range(100):
            if sim.goal_reached(state):
                break
            prompt = build_prompt(task, "helpful", state, sim)
            step, line = build_prompt(task, "step", state, sim), prompt.splitlines()[-2]
            assert prompt == step.removesuffix(RESPONSE_MARKER) + line + "\n" + RESPONSE_MARKER
            listed = line.removeprefix("helpful: ")
            assert line.startswith("helpful: ") and listed
            applicable = {str(a): a for a in sim.applicable(state)}
            actions = [applicable[text] for text in listed.replace(") (", ")\n(").splitlines()]  # each applies
            state = next(after for a in actions if (after := sim.apply(state, a)) not in seen)
            seen.add(state)
        assert sim.goal_reached(state), problem
        assert build_prompt(task, "helpful", state, sim).endswith("\nhelpful: \n" + RESPONSE_MARKER)  # nothing left


def test_every_line_format_prunes_to_the_whole_applicable_helpful_line() -> None:
    """State mode prunes a model of any format with a helpful line to one set: the ``helpful`` format's line,
    the ranked formats' whole line (``ranked-best`` shows only its lowest-change part); other formats, none."""
    from gideon_cd.lm.prompts import LINE_FORMATS, PROMPT_FORMATS, helpful_actions, helpful_set

    task = load_task(domain_path("gripper"), domains_dir() / "gripper" / "examples" / "problem_00001.pddl")
    sim = Simulator(task)
    rng, state = random.Random(0), sim.initial_state
    for _ in range(20):
        line = {a for a in sim.applicable(state) if str(a) in helpful_actions(sim, state)}
        assert line, "gripper's examples have no dead end"
        for fmt in PROMPT_FORMATS:
            build_prompt(task, fmt, state, sim)  # a ranked prompt first, as the plan loop prompts, then prunes
            assert helpful_set(sim, fmt, state) == (line if fmt in LINE_FORMATS else None), fmt
        state = sim.apply(state, rng.choice(sim.applicable(state)))


@pytest.mark.parametrize("name", ["gripper", "ferry", "miconic"])
def test_the_ranked_prompt_is_the_helpful_line_by_change_in_h_ff(name: str) -> None:
    """``ranked``: the domain and the helpful line, each action with its successor's h_FF less the state's, lowest
    first; always taking the first action still allowed (loop avoidance, no model) solves these domains' examples."""
    from gideon_cd.planners.relaxed import RelaxedTask

    for problem in sorted((domains_dir() / name / "examples").glob("*.pddl")):
        task = load_task(domain_path(name), problem)
        sim = Simulator(task)
        relaxed = RelaxedTask(sim)
        state, seen = sim.initial_state, {sim.initial_state}
        for _ in range(100):
            if sim.goal_reached(state):
                break
            prompt, helpful = build_prompt(task, "ranked", state, sim), build_prompt(task, "helpful", state, sim)
            head, line, marker = prompt.split("\n", 2)
            assert head == f"domain: {task.domain_name}" and marker == RESPONSE_MARKER
            items = re.findall(r"(\([^()]*\)) (dead|[+-]\d+)", line)
            assert sorted(action for action, _ in items) == re.findall(r"\([^()]*\)", helpful.splitlines()[-2])
            assert items == sorted(items, key=lambda item: (int(item[1]), item[0])), "lowest change first"
            applicable = {str(a): a for a in sim.applicable(state)}
            h = relaxed.evaluate(state)[0]
            for text, delta in items:
                assert relaxed.evaluate(sim.apply(state, applicable[text]))[0] - h == int(delta)
            state = next(after for text, _ in items if (after := sim.apply(state, applicable[text])) not in seen)
            seen.add(state)
        assert sim.goal_reached(state), problem


@pytest.mark.parametrize("name", ["blocksworld", "spanner"])
def test_the_ranked_todo_prompt_is_the_ranked_prompt_with_the_unmet_goals_before_the_line(name: str) -> None:
    """``ranked-todo``: the ``ranked`` prompt with a ``todo:`` line, the goal conjuncts false in the state, after the
    domain; along a plan the line shrinks to nothing at the goal."""
    for problem in sorted((domains_dir() / name / "examples").glob("*.pddl")):
        task = load_task(domain_path(name), problem)
        sim = Simulator(task)
        goals = conjuncts(task.goal)
        state = sim.initial_state
        for action in [*parse_plan(problem.with_suffix(".plan").read_text()).actions, None]:
            head, rest = build_prompt(task, "ranked", state, sim).split("\n", 1)
            unmet = [format_formula(g) for g in goals if not sim.holds(g, state, {})]
            assert build_prompt(task, "ranked-todo", state, sim) == f"{head}\ntodo: {' '.join(unmet)}\n{rest}"
            if action is not None:
                state = sim.apply(state, action)
        assert unmet == [], problem


@pytest.mark.parametrize("name", ["gripper", "ferry", "spanner"])
def test_the_ranked_best_prompt_keeps_the_ranked_todo_lines_actions_of_the_lowest_change(name: str) -> None:
    """``ranked-best``: the ``ranked-todo`` prompt whose helpful line holds only its actions of the lowest change,
    in the same order, so the line is never empty where ``ranked-todo``'s is not."""
    cut = 0
    for problem in sorted((domains_dir() / name / "examples").glob("*.pddl")):
        task = load_task(domain_path(name), problem)
        sim = Simulator(task)
        state = sim.initial_state
        for action in parse_plan(problem.with_suffix(".plan").read_text()).actions:
            full = build_prompt(task, "ranked-todo", state, sim)
            head, line = full.removesuffix(RESPONSE_MARKER).rsplit("helpful: ", 1)
            items = re.findall(r"(\([^)]*\)) (\S+)", line)
            lowest = items[0][1]
            kept = " ".join(f"{a} {d}" for a, d in items if d == lowest)
            assert build_prompt(task, "ranked-best", state, sim) == f"{head}helpful: {kept}\n{RESPONSE_MARKER}"
            cut += kept != line.strip()
            state = sim.apply(state, action)
    assert cut, "some line has actions of more than one change"
