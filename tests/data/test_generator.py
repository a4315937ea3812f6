"""The problem generator: contract, reproducibility, uniqueness, DPGC semantics, the joint-bar reference, the CLI."""

from __future__ import annotations

import collections
import copy
import hashlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gideon_cd.cli import main
from gideon_cd.data.dpgc import load_dpgc
from gideon_cd.data.generator import (
    GeneratedProblem,
    ProblemGenerator,
    generate_problems,
    problem_key,
    problem_key_from_file,
    problem_key_from_text,
)
from gideon_cd.errors import ConfigError
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import Task, load_task, parse_task
from gideon_cd.pddl.writer import format_problem
from gideon_cd.resources import domain_path, dpgc_dir
from tests.helpers.paths import DPGC_FIXTURES

FIXTURES = DPGC_FIXTURES
TOY_DOMAIN = FIXTURES / "toy_domain.pddl"
TOY = FIXTURES / "toy.json"
JOINT_BAR = domain_path("joint_bar")
JOINT_BAR_CFG = dpgc_dir() / "joint_bar.json"
FACT = re.compile(r"\(([^()]+)\)")


def task_of(domain: Path, problem_text: str) -> Task:
    """A generated problem's task over the domain file ``domain``."""
    return parse_task(domain.read_text(), problem_text, domain_file=str(domain))


def _toy(n: int = 200, **kwargs) -> list[GeneratedProblem]:
    return list(generate_problems(TOY_DOMAIN, TOY, n, **kwargs))


def _write_config(tmp_path: Path, cfg: dict) -> Path:
    path = tmp_path / "cfg.json"
    path.write_text(json.dumps(cfg))
    return path


# --- contract ------------------------------------------------------------------------------


def test_problems_load_and_their_key_is_problem_key_of_the_loaded_task():
    problems = _toy(150, seed=7)
    assert [p.name for p in problems] == [f"toy_{i}" for i in range(1, 151)]
    for p in problems:
        task = task_of(TOY_DOMAIN, p.text)
        assert task.problem_name == p.name and task.domain_name == "toy"
        assert "(:domain toy)" in p.text
        assert problem_key(task) == p.key == problem_key_from_text(TOY_DOMAIN.read_text(), p.text)
    assert len({p.key for p in problems}) == len(problems)


def test_joint_bar_problems_load_and_keys_match():
    problems = list(generate_problems(JOINT_BAR, JOINT_BAR_CFG, 30, seed=1))
    for p in problems:
        assert problem_key(task_of(JOINT_BAR, p.text)) == p.key


def test_same_seed_same_bytes_other_seed_other_problems():
    a, b = _toy(60, seed=3), _toy(60, seed=3)
    assert [p.text for p in a] == [p.text for p in b]
    c = _toy(60, seed=4)
    assert len({p.key for p in a} & {p.key for p in c}) < 5


def test_reproducible_across_processes_and_hash_seeds():
    code = (
        "import hashlib; from gideon_cd.data.generator import generate_problems as g; "
        f"print(hashlib.sha256(''.join(p.text for p in g({str(TOY_DOMAIN)!r}, {str(TOY)!r}, 40, seed=5))"
        ".encode()).hexdigest())"
    )
    digests = set()
    for hash_seed in ("1", "2"):
        env = {**os.environ, "PYTHONHASHSEED": hash_seed}
        digests.add(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True).stdout)
    expected = hashlib.sha256("".join(p.text for p in _toy(40, seed=5)).encode()).hexdigest()
    assert digests == {expected + "\n"}


def test_problems_by_index_match_a_full_run():
    """A resumed run (start_index, exclude_keys = keys seen before) yields what the full run yields."""
    full = list(generate_problems(JOINT_BAR, JOINT_BAR_CFG, 12, seed=2))
    tail = list(
        generate_problems(JOINT_BAR, JOINT_BAR_CFG, 4, seed=2, start_index=9, exclude_keys=[p.key for p in full[:8]])
    )
    assert tail == full[8:]


def test_duplicates_are_redrawn_deterministically_and_the_quota_is_met(tmp_path):
    # 2 angles x 2 centre joints -> 4 distinct problems; collisions are frequent.
    cfg = _small_config(2, 2)
    path = _write_config(tmp_path, cfg)
    problems = list(generate_problems(JOINT_BAR, path, 4))
    assert len({p.key for p in problems}) == 4
    gen = ProblemGenerator(JOINT_BAR, path)
    seen: set[str] = set()
    for i in range(1, 5):
        seen.add(gen.problem(i, seen).key)
    assert gen.duplicates > 0
    resumed = list(generate_problems(JOINT_BAR, path, 2, start_index=3, exclude_keys={p.key for p in problems[:2]}))
    assert resumed == problems[2:]


def test_a_config_that_cannot_give_n_distinct_problems_fails_clearly(tmp_path):
    path = _write_config(tmp_path, _small_config(2, 2))
    with pytest.raises(ConfigError, match="cannot produce another distinct problem") as info:
        list(generate_problems(JOINT_BAR, path, 5))
    assert info.value.file == str(path)
    keys = [p.key for p in generate_problems(JOINT_BAR, path, 2)]
    remaining = list(generate_problems(JOINT_BAR, path, 2, exclude_keys=keys, start_index=3))
    assert not set(keys) & {p.key for p in remaining}
    with pytest.raises(ConfigError):
        list(generate_problems(JOINT_BAR, path, 3, exclude_keys=keys))


def _small_config(n_angles: int, n_centre: int) -> dict:
    """A joint_bar config with n_centre x n_angles distinct problems: centre joint, initial angle of joint1."""
    return {
        "problem_prefix": "small",
        "domain_name": "joint_bar",
        "objects_pools": {
            "joints": {"object_type": "joint", "count": n_centre, "name_prefix": "joint"},
            "joint1": {"object_type": "joint", "names": ["joint1"]},
            "angles": {"object_type": "angle", "names": ["angle0", "angle15", "angle30"][:n_angles]},
            "target": {"object_type": "angle", "names": ["angle345"]},
        },
        "predicates_pools": {
            "centre": {"in-centre": {"args": ["joints"]}},
            "init": {"angle_joint": {"args": ["angles", "joint1"]}},
            "goal": {"angle_joint": {"args": ["angles", "joint1"]}},
        },
        "init_state": {"predicates": {"pools": ["centre", "init"]}},
        "constant_goal_state": "(angle_joint angle345 joint1)",
        "constraints": {"allow_trivial": False},
    }


def test_trivial_problems_are_discarded_unless_allowed(tmp_path):
    cfg = _small_config(3, 1)
    del cfg["constant_goal_state"]  # goal: joint1 at one of 3 angles, as is the initial angle
    cfg["goal_state"] = {"predicates": {"pools": ["goal"]}}
    path = _write_config(tmp_path, cfg)
    gen = ProblemGenerator(JOINT_BAR, path)
    problems = [gen.problem(i) for i in range(1, 40)]
    assert gen.trivial > 0
    for p in problems:
        sim = Simulator(task_of(JOINT_BAR, p.text))
        assert not sim.goal_reached(sim.initial_state)
    cfg["constraints"]["allow_trivial"] = True
    allowed = [ProblemGenerator(JOINT_BAR, _write_config(tmp_path, cfg)).problem(i) for i in range(1, 40)]
    sims = [Simulator(task_of(JOINT_BAR, p.text)) for p in allowed]
    assert any(sim.goal_reached(sim.initial_state) for sim in sims)


def test_trivial_check_evaluates_quantified_constant_goals():
    # toy goal: (forall (?b - ball) (not (in ?b blue))) and (marked X); boxes are filled in order red, green.
    problems = _toy(200)
    for p in problems:
        sim = Simulator(task_of(TOY_DOMAIN, p.text))
        assert not sim.goal_reached(sim.initial_state)


@settings(max_examples=30, deadline=None)
@given(st.randoms(use_true_random=False))
def test_problem_key_ignores_order_names_and_layout(random):
    p = _JB_SAMPLE[random.randrange(len(_JB_SAMPLE))]
    text = p.text
    init_start, goal_start = text.index("(:init") + len("(:init"), text.index("(:goal")
    init_facts = FACT.findall(text[init_start:goal_start])
    goal_facts = FACT.findall(text[goal_start:])
    random.shuffle(init_facts)
    random.shuffle(goal_facts)
    objects = text[text.index("(:objects") + 9 : init_start - len("(:init")].strip()[:-1].splitlines()
    random.shuffle(objects)
    shuffled = (
        f"(define (problem renamed_{random.randrange(99)})\n(:domain joint_bar)\n(:objects {' '.join(objects)})\n"
        f"(:init {' '.join(f'({f})' for f in init_facts)})\n"
        f"(:goal (and {' '.join(f'({f})' for f in goal_facts)} (and ({goal_facts[0]}))))\n)"
    )
    assert problem_key_from_text(JOINT_BAR.read_text(), shuffled) == p.key
    changed = shuffled.replace(f"({init_facts[0]})", "", 1)
    assert problem_key_from_text(JOINT_BAR.read_text(), changed) != p.key


_JB_SAMPLE = list(generate_problems(JOINT_BAR, JOINT_BAR_CFG, 10, seed=11))


# --- DPGC semantics on the toy config ------------------------------------------------------


def _facts(problem: GeneratedProblem, section: str) -> list[tuple[str, ...]]:
    text = problem.text
    start = text.index("(:init") if section == "init" else text.index("(:goal")
    end = text.index("(:goal") if section == "init" else len(text)
    return [tuple(f.split()) for f in FACT.findall(text[start:end])]


def test_object_pools_counts_patterns_names_and_overlap():
    counts = collections.Counter()
    for p in _toy(200):
        task = task_of(TOY_DOMAIN, p.text)
        rooms = [o for o, t in task.objects.items() if t == "room" and o != "hall"]
        assert rooms == [f"room{i}" for i in range(1, len(rooms) + 1)]
        counts[len(rooms)] += 1
        assert task.objects_of("ball") == ("ball10", "ball15", "ball20", "ball25", "ball30", "ball35")
        assert task.objects_of("box") == ("red", "green", "blue")  # declared once, most specific type
        assert "    red green blue - box)\n" in p.text and "- thing" not in p.text
    assert set(counts) == {3, 4, 5} and min(counts.values()) > 40


def test_sync_tags_shift_and_wrap_rings_and_respect_non_rings():
    ring_balls = ["ball10", "ball15", "ball20", "ball25", "ball30", "ball35"]
    wraps = 0
    seen_pairs = set()
    for p in _toy(300):
        init = _facts(p, "init")
        rooms = sorted({a for f in init if f[0] == "adj" for a in f[1:] if a != "hall"} | {"room1"})
        n_rooms = len(re.findall(r"\broom\d+\b", p.text.split("(:init")[0]))
        adj = [f[1:] for f in init if f[0] == "adj" and f[1] != "hall"]
        assert len(adj) == 2 and rooms
        # rooms$r, rooms$r+1 on a sequential ring: (r, r+1), (r+1, r+2), wrapping at the pool's drawn size
        (a, b), (c, d) = adj
        num = [int(x[4:]) for x in (a, b, c, d)]
        assert b == c and num[1] == num[0] % n_rooms + 1 and num[3] == num[2] % n_rooms + 1
        wraps += num[3] < num[2] or num[1] < num[0]
        ins = [f[1:] for f in init if f[0] == "in"]
        pairs = [f[1:] for f in init if f[0] == "pair"]
        if ins:
            assert [box for _, box in ins] == ["red", "green"]  # sequential mutex boxes
            i, j = (ring_balls.index(ball) for ball, _ in ins)
            assert j == (i + 1) % 6
            ((x, y),) = pairs
            xi, yi = ring_balls.index(x), ring_balls.index(y)
            assert yi == xi + 2  # line_balls$p-1, $p+1: never wraps (ring false)
            seen_pairs.add(xi)
        else:
            assert not pairs
    assert wraps > 0 and seen_pairs == {0, 1, 2, 3}


def test_mutex_probability_and_mutex_groups():
    boxed = lights = 0
    empties = []
    problems = _toy(400)
    for p in problems:
        init = _facts(p, "init")
        at = [f for f in init if f[0] == "at"]
        assert 1 <= len(at) <= 3
        balls = [f[1] for f in at]
        assert len(set(balls)) == len(balls)  # mutex pool: each ball at most once per problem
        has_in = any(f[0] == "in" for f in init)
        has_empty = [f for f in init if f[0] == "empty"]
        assert not (has_in and has_empty)  # one pool of the mutex group
        boxed += has_in
        if not has_in:
            empties.append(len(has_empty))
        lit = [f for f in init if f[0] == "lit" and f[1] != "hall"]
        marked = [f for f in init if f[0] == "marked"]
        assert len(lit) + len(marked) == 1
        lights += bool(lit)
    assert 0.17 < boxed / len(problems) < 0.33  # mutex_prob 0.25 / 0.75
    # missing mutex_prob: uniform, but half the "marks" draws repeat the goal's mark and are trivial
    # (blue is never filled), so they are redrawn: lights are kept 0.5 / 0.75 = 2/3 of the time.
    assert 0.58 < lights / len(problems) < 0.75
    assert 1.2 < sum(empties) / len(empties) < 1.8  # 3 instances kept with probability 0.5
    assert max(empties) == 3 and min(empties) == 0


# --- the joint-bar reference distribution --------------------------------------------------


def _parse_reference_like(text: str) -> dict:
    init = text[text.index("(:init") : text.index("(:goal")]
    goal = text[text.index("(:goal") :]
    objects = text[text.index("(:objects") : text.index("(:init")]
    static = [f for f in FACT.findall(init) if f.split()[0] in ("link-before", "affected", "angle-before", "connected")]
    var = [tuple(f.split()) for f in FACT.findall(init) if f not in static]
    return {
        "objects": " ".join(objects.split()),
        "static": sorted(static),  # the order of facts means nothing (the generator writes them sorted)
        "var": var,
        "goal": [tuple(f.split()) for f in FACT.findall(goal) if f != "and"],
    }


def _profile(problems: list[dict]) -> dict:
    angles = collections.Counter()
    grasped = 0
    for p in problems:
        var = p["var"]
        assert [f[2] for f in var if f[0] == "angle_joint"] == ["joint1", "joint2", "joint3"]
        assert [f[2] for f in p["goal"]] == ["joint1", "joint2", "joint3"] and all(
            f[0] == "angle_joint" for f in p["goal"]
        )
        assert sum(f[0] == "in-centre" for f in var) == 1
        hands = [f[1] for f in var if f[0] == "in-hand"]
        grasps = [f[1:] for f in var if f[0] == "grasp"]
        free = [f[1] for f in var if f[0] == "free"]
        if hands:
            grasped += 1
            lo, hi = hands
            assert int(hi[4:]) == int(lo[4:]) + 1  # two adjacent links, never link4-link1
            assert grasps == [("gleft", lo), ("gright", hi)] and not free
        else:
            assert free == ["gleft", "gright"] and not grasps
        angles.update(f[1] for f in var + p["goal"] if f[0] == "angle_joint")
    total = sum(angles.values())
    return {"grasped": grasped / len(problems), "angles": {a: n / total for a, n in angles.items()}}


def _generated(name: str, n: int) -> list[dict]:
    problems = generate_problems(domain_path(name), dpgc_dir() / f"{name}.json", n)
    return [_parse_reference_like(p.text) for p in problems]


@pytest.mark.parametrize("name,kind", [("joint_bar", "no-macro"), ("joint_bar_25", "macro")])
def test_joint_bar_configs_reproduce_the_reference_distribution(reference_dir, name, kind):
    reference = [
        _parse_reference_like(p.read_text()) for p in sorted((reference_dir / kind / "problems").glob("*.pddl"))
    ]
    assert len(reference) == 100
    generated = _generated(name, 300)
    assert len({p["objects"] for p in reference}) == 1
    assert {p["objects"] for p in generated} == {p["objects"] for p in reference}
    assert {tuple(p["static"]) for p in generated} == {tuple(p["static"]) for p in reference}
    ref, gen = _profile(reference), _profile(generated)
    assert abs(gen["grasped"] - 0.6) < 0.07 and abs(gen["grasped"] - ref["grasped"]) < 0.1
    assert set(gen["angles"]) == set(ref["angles"])  # the same 7 angles, 270..345 and 0
    assert all(abs(f - 1 / 7) < 0.04 for f in gen["angles"].values())
    centre = collections.Counter(f[1] for p in generated for f in p["var"] if f[0] == "in-centre")
    pairs = collections.Counter(next((f[1] for f in p["var"] if f[0] == "in-hand"), None) for p in generated)
    assert set(centre) == {"joint1", "joint2", "joint3"} and min(centre.values()) > 70
    assert set(pairs) == {None, "link1", "link2", "link3"} and min(pairs[f"link{i}"] for i in (1, 2, 3)) > 40


@pytest.mark.parametrize("name", ["joint_bar", "joint_bar_25"])
def test_joint_bar_configs_match_the_bundled_examples(name):
    """The bundled examples are reference problems: same objects, static facts and layout."""
    examples = sorted((domain_path(name).parent / "examples").glob("*.pddl"))
    parsed = [_parse_reference_like(p.read_text()) for p in examples]
    generated = _generated(name, 20)
    assert {p["objects"] for p in generated} == {p["objects"] for p in parsed}
    assert {tuple(p["static"]) for p in generated} == {tuple(p["static"]) for p in parsed}
    _profile(parsed + generated)  # the structural checks hold for both
    first = next(generate_problems(domain_path(name), dpgc_dir() / f"{name}.json", 1))
    task = task_of(domain_path(name), first.text)
    # written by the PDDL writer, byte for byte (the generator keeps the drawn order of the facts)
    facts = _facts(first, "init")
    assert set(facts) == task.init
    objects = [(o, t) for o, t in task.objects.items() if o not in task.domain_constants]
    assert first.text == format_problem(f"{name}_1", task.domain_name, objects, facts, task.goal)


# --- the CLI -------------------------------------------------------------------------------


def test_cli_writes_problems_and_a_rerun_is_idempotent(tmp_path, capsys):
    out = tmp_path / "problems"
    args = ["generate", "joint_bar", "-n", "12", "--out", str(out), "--seed", "9", "--quiet"]
    assert main(args) == 0
    files = sorted(out.glob("*.pddl"))
    assert len(files) == 12 and not list(out.glob(".*"))
    expected = {p.name: p.text for p in generate_problems(JOINT_BAR, JOINT_BAR_CFG, 12, seed=9)}
    assert {f.stem: f.read_text() for f in files} == expected
    assert "12 problem(s) written" in capsys.readouterr().out
    stamps = {f: f.stat().st_mtime_ns for f in files}
    (out / "joint_bar_5.pddl").unlink()  # as if interrupted
    assert main(args) == 0
    assert "1 problem(s) written to" in (rerun := capsys.readouterr().out) and "11 already there" in rerun
    assert all(f.stat().st_mtime_ns == stamps[f] for f in files if f.name != "joint_bar_5.pddl")
    assert (out / "joint_bar_5.pddl").read_text() == expected["joint_bar_5"]
    assert main([*args[:-3], "--seed", "10", "--quiet"]) == 2
    assert "exists with other content" in capsys.readouterr().err


def test_cli_exclude_avoids_problems_of_another_folder(tmp_path, capsys):
    config = _write_config(tmp_path, _small_config(2, 2))
    first, second = tmp_path / "a", tmp_path / "b"
    base = ["generate", str(JOINT_BAR), "--dpgc", str(config), "--quiet"]
    assert main([*base, "-n", "2", "--out", str(first)]) == 0
    assert main([*base, "-n", "2", "--out", str(second), "--exclude", str(first), "--start-index", "3"]) == 0
    keys = lambda d: {problem_key_from_file(JOINT_BAR, f) for f in d.glob("*.pddl")}  # noqa: E731
    assert len(keys(first) | keys(second)) == 4
    assert (
        main([*base, "-n", "1", "--out", str(tmp_path / "c"), "--exclude", str(first), "--exclude", str(second)]) == 2
    )
    assert "cannot produce another distinct problem" in capsys.readouterr().err


def test_cli_needs_a_config_for_a_domain_file(tmp_path, capsys):
    assert main(["generate", str(TOY_DOMAIN), "-n", "1", "--out", str(tmp_path)]) == 2
    assert "give --dpgc CONFIG" in capsys.readouterr().err


def test_config_object_can_be_reused():
    config = load_dpgc(copy.deepcopy(json.loads(TOY.read_text())), TOY_DOMAIN)
    assert [p.text for p in generate_problems(TOY_DOMAIN, config, 5)] == [p.text for p in _toy(5)]


# --- property: any config either fails with ConfigError or yields loadable, keyed problems --


_TOY_TYPES = {"ball": "ball", "box": "box", "room": "room"}
_TOY_PREDICATES = {"at": ("ball", "room"), "in": ("ball", "box"), "adj": ("room", "room"), "pair": ("ball", "ball")}


@st.composite
def _configs(draw) -> dict:
    pools = {}
    for i, typ in enumerate(draw(st.lists(st.sampled_from(sorted(_TOY_TYPES)), min_size=1, max_size=4))):
        lo = draw(st.integers(1, 4))
        pools[f"p{i}"] = {
            "object_type": typ,
            "count": draw(st.sampled_from([lo, [lo, lo + draw(st.integers(0, 2))]])),
            "name_prefix": f"{typ}x",
            "mutex": draw(st.booleans()),
            "sequential": draw(st.booleans()),
            "ring": draw(st.booleans()),
        }
    by_type = {}
    for name, pool in pools.items():
        by_type.setdefault(pool["object_type"], []).append(name)
    predicate_pools = {}
    for k in range(draw(st.integers(1, 3))):
        specs = {}
        for pred in draw(st.lists(st.sampled_from(sorted(_TOY_PREDICATES)), min_size=1, max_size=3, unique=True)):
            args = []
            for typ in _TOY_PREDICATES[pred]:
                if typ not in by_type:
                    break
                ref = draw(st.sampled_from(by_type[typ]))
                tag = draw(st.sampled_from(["", "$a", "$a+1", "$b-1", "$b"]))
                args.append(ref + tag)
            else:
                specs[pred] = {
                    "count": draw(st.sampled_from([0, 1, 2, [0, 2], [1, 3]])),
                    "args": args,
                    "probability": draw(st.sampled_from([1.0, 0.5])),
                }
        if specs:
            predicate_pools[f"q{k}"] = specs
    names = sorted(predicate_pools)
    init = {"pools": names[:1]}
    if len(names) > 2:
        init["mutex_pools"] = [names[1:]]
    return {
        "problem_prefix": "prop",
        "domain_name": "toy",
        "objects_pools": pools,
        "predicates_pools": predicate_pools,
        "init_state": {"predicates": init},
        "goal_state": {"predicates": {"pools": names[-1:]}},
        "constraints": {"allow_trivial": draw(st.booleans())},
    }


@settings(max_examples=60, deadline=None)
@given(_configs(), st.integers(0, 3))
def test_random_configs_fail_cleanly_or_give_loadable_problems(cfg, seed):
    try:
        config = load_dpgc(cfg, TOY_DOMAIN)
    except ConfigError as exc:
        assert exc.json_path
        return
    try:
        problems = list(generate_problems(TOY_DOMAIN, config, 6, seed=seed))
    except ConfigError as exc:
        assert "cannot produce another distinct problem" in str(exc)
        return
    assert len({p.key for p in problems}) == len(problems) == 6
    for p in problems:
        task = task_of(TOY_DOMAIN, p.text)
        assert problem_key(task) == p.key
        if not config.allow_trivial:
            sim = Simulator(task)
            assert not sim.goal_reached(sim.initial_state)


def test_generated_files_round_trip_through_load_task(tmp_path):
    """Written to disk, a generated problem loads (as a file) into the task its key was drawn from."""
    for p in _JB_SAMPLE[:3]:
        path = tmp_path / f"{p.name}.pddl"
        path.write_text(p.text)
        task = load_task(JOINT_BAR, path)
        assert problem_key(task) == p.key and task.problem_name == p.name
    again = list(generate_problems(JOINT_BAR, JOINT_BAR_CFG, 10, seed=11))
    assert [q.text for q in again] == [q.text for q in _JB_SAMPLE]  # deterministic
