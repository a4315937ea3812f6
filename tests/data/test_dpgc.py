"""DPGC loading: every kind of bad config fails before drawing, with its JSON path, on one line."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from gideon_cd.cli import main
from gideon_cd.data.dpgc import load_dpgc, schema
from gideon_cd.errors import ConfigError
from gideon_cd.resources import domain_path, dpgc_dir
from tests.helpers.paths import DPGC_FIXTURES

FIXTURES = DPGC_FIXTURES
JOINT_BAR = domain_path("joint_bar")
BASE = json.loads((dpgc_dir() / "joint_bar.json").read_text())
TOY_DOMAIN = FIXTURES / "toy_domain.pddl"
TOY = json.loads((FIXTURES / "toy.json").read_text())


def _set(path: str, value):
    """A mutation that sets the dotted ``path`` (``a.b.0.c``) of a config to ``value`` (``DELETE`` removes it)."""

    def apply(cfg: dict) -> None:
        *parents, last = path.split(".")
        node = cfg
        for part in parents:
            node = node[int(part)] if isinstance(node, list) else node[part]
        key = int(last) if isinstance(node, list) else last
        if value is DELETE:
            del node[key]
        else:
            node[key] = value

    return apply


DELETE = object()

# (case id, mutation, JSON path in the message, fragment of the message)
BAD = [
    ("missing-key", _set("problem_prefix", DELETE), "$", "'problem_prefix' is a required property"),
    ("unknown-key", _set("objects_pools.links.colour", "red"), "objects_pools.links", "unknown key ('colour'"),
    ("wrong-type", _set("objects_pools.links.count", "four"), "objects_pools.links.count", "count must be"),
    (
        "negative-count",
        _set("predicates_pools.grasped.in-hand.count", -1),
        "predicates_pools.grasped.in-hand.count",
        "minimum of 0",
    ),
    ("bad-name", _set("objects_pools.links.name_prefix", "1link"), "objects_pools.links.name_prefix", "not a valid"),
    ("no-names", _set("objects_pools.links.name_prefix", DELETE), "objects_pools.links", "needs 'names'"),
    (
        "probability",
        _set("predicates_pools.free.free.probability", 1.5),
        "predicates_pools.free.free.probability",
        "maximum",
    ),
    (
        "zero-step",
        _set("objects_pools.angles.name_pattern", [0, 0]),
        "objects_pools.angles.name_pattern[1]",
        "step of name_pattern must not be 0",
    ),
    ("domain-name", _set("domain_name", "blocks"), "domain_name", "named 'joint_bar'"),
    (
        "unknown-type",
        _set("objects_pools.links.object_type", "bar"),
        "objects_pools.links.object_type",
        "unknown type 'bar'",
    ),
    ("range-order", _set("objects_pools.links.count", [4, 2]), "objects_pools.links.count", "min > max"),
    ("names-count", _set("objects_pools.grippers.count", 3), "objects_pools.grippers.count", "larger than the 2"),
    (
        "type-conflict",
        _set("objects_pools.joint_angles.names", ["link1"]),
        "objects_pools.joint_angles.names",
        "object 'link1' has type angle here but link",
    ),
    (
        "unknown-predicate",
        _set("predicates_pools.free.hold", {"args": ["grippers"]}),
        "predicates_pools.free.hold",
        "unknown predicate",
    ),
    (
        "arity",
        _set("predicates_pools.free.free.args", ["grippers", "links"]),
        "predicates_pools.free.free.args",
        "takes 1 argument",
    ),
    (
        "arg-type",
        _set("predicates_pools.grasped.grasp.args", ["grippers", "centre_joint"]),
        "predicates_pools.grasped.grasp.args[1]",
        "holds objects of type joint, but argument 2 of 'grasp' must be of type link",
    ),
    (
        "unknown-pool",
        _set("predicates_pools.free.free.args", ["hands"]),
        "predicates_pools.free.free.args[0]",
        "unknown object pool",
    ),
    (
        "tag-syntax",
        _set("predicates_pools.grasped.in-hand.args", ["links$0+x"]),
        "predicates_pools.grasped.in-hand.args[0]",
        "bad sync tag",
    ),
    (
        "tag-empty",
        _set("predicates_pools.grasped.in-hand.args", ["links$"]),
        "predicates_pools.grasped.in-hand.args[0]",
        "bad sync tag",
    ),
    (
        "tag-span",
        _set("predicates_pools.grasped.in-hand.count", 5),
        "predicates_pools.grasped.in-hand.args[0]",
        "spans 5 consecutive objects of pool 'links', which is not a ring",
    ),
    (
        "mutex-capacity",
        _set("predicates_pools.goal_angles.angle_joint.count", 4),
        "predicates_pools.goal_angles.angle_joint.args[1]",
        "mutex pool 'goal_joints' may hold only 3 object(s), but one problem can draw 4",
    ),
    (
        "mutex-capacity-shared",
        _set("predicates_pools.goal_angles.angle_joint.args", ["joint_angles", "init_joints"]),
        "predicates_pools.goal_angles.angle_joint.args[1]",
        "can draw 6",
    ),
    (
        "unknown-state-pool",
        _set("init_state.predicates.pools", ["angles0"]),
        "init_state.predicates.pools[0]",
        "unknown predicate",
    ),
    (
        "unknown-mutex-pool",
        _set("init_state.predicates.mutex_pools", [["grasped", "loose"]]),
        "init_state.predicates.mutex_pools[0][1]",
        "unknown predicate pool 'loose'",
    ),
    (
        "prob-sum",
        _set("init_state.predicates.mutex_prob", [[0.6, 0.6]]),
        "init_state.predicates.mutex_prob[0]",
        "sum to 1.2, not 1",
    ),
    (
        "prob-length",
        _set("init_state.predicates.mutex_prob", [[1.0]]),
        "init_state.predicates.mutex_prob[0]",
        "1 probabilities for",
    ),
    (
        "prob-groups",
        _set("init_state.predicates.mutex_prob", [[0.6, 0.4], [1]]),
        "init_state.predicates.mutex_prob[1]",
        "2 probability",
    ),
    ("functions", _set("init_state.functions", {"pools": []}), "init_state.functions", "not supported yet"),
    ("functions-goal", _set("goal_state.functions", {}), "goal_state.functions", "not supported yet"),
    ("functions-pools", _set("functions_pools", {}), "functions_pools", "not supported yet"),
    (
        "constant-predicate",
        _set("constant_initial_state", "(link-before link1 link2)\n  (welded joint1)"),
        "constant_initial_state",
        "line 2, column 4: undeclared predicate 'welded'",
    ),
    (
        "constant-object",
        _set("constant_initial_state", "(link-before link1 link9)"),
        "constant_initial_state",
        "link9",
    ),
    ("constant-parens", _set("constant_goal_state", "(free gleft))"), "constant_goal_state", "unbalanced ')'"),
    ("constant-open", _set("constant_initial_state", "(free gleft"), "constant_initial_state", "unclosed"),
    (
        "constant-range",
        lambda c: (_set("objects_pools.links.count", [3, 4])(c), _set("constant_initial_state", "(in-hand link4)")(c)),
        "constant_initial_state",
        "'link4' is not declared in every problem",
    ),
    ("constraints", _set("constraints.allow_trival", True), "constraints", "unknown key"),
]


def _write(tmp_path: Path, mutate) -> Path:
    cfg = copy.deepcopy(BASE)
    mutate(cfg)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(cfg, indent=2))
    return path


@pytest.mark.parametrize("mutate,where,fragment", [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_bad_config_names_its_json_path_on_one_line(tmp_path, capsys, mutate, where, fragment):
    config = _write(tmp_path, mutate)
    out = tmp_path / "out"
    rc = main(["generate", str(JOINT_BAR), "--dpgc", str(config), "-n", "3", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith(f"error: {config}: at {where}: "), err
    assert fragment in err, err
    assert not out.exists(), "nothing is written for a bad config"


def test_bad_config_raises_config_error_with_json_path(tmp_path):
    config = _write(tmp_path, _set("predicates_pools.grasped.grasp.args", ["grippers", "centre_joint"]))
    with pytest.raises(ConfigError) as info:
        load_dpgc(config, JOINT_BAR)
    assert info.value.json_path == "predicates_pools.grasped.grasp.args[1]"
    assert info.value.file == str(config)


def test_json_syntax_error_has_line_and_column(tmp_path, capsys):
    config = tmp_path / "broken.json"
    config.write_text('{\n  "problem_prefix": "x",\n  "domain_name": "joint_bar"\n  "objects_pools": {}\n}\n')
    with pytest.raises(ConfigError) as info:
        load_dpgc(config, JOINT_BAR)
    assert (info.value.line, info.value.column) == (4, 3)
    rc = main(["generate", str(JOINT_BAR), "--dpgc", str(config), "-n", "1", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith(f"error: {config}:4:3: invalid JSON: Expecting ','")


def test_duplicate_key_is_an_error_with_its_path(tmp_path):
    text = (dpgc_dir() / "joint_bar.json").read_text()
    text = text.replace('"in-centre": {', '"free": {"count": 2, "args": ["grippers"]},\n"in-centre": {', 1)
    text = text.replace('"free": {\n', '"free": {\n', 1)
    config = tmp_path / "dup.json"
    cfg = json.loads(text)
    config.write_text(
        json.dumps(cfg).replace('"free": {"in-centre"', '"free": {"free": {"args": ["grippers"]}, "in-centre"')
    )
    with pytest.raises(ConfigError, match="key 'free' is given twice") as info:
        load_dpgc(config, JOINT_BAR)
    assert info.value.json_path == "predicates_pools.free"


@pytest.mark.parametrize(
    "content,fragment",
    [(None, "DPGC file not found"), (b"\xff\xfe{}", "not UTF-8"), (b"[1, 2]", "one JSON object")],
)
def test_unreadable_files(tmp_path, content, fragment):
    path = tmp_path / "c.json"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(ConfigError, match=fragment):
        load_dpgc(path, JOINT_BAR)


def test_bundled_configs_load_and_match_the_schema_file():
    for name in ("joint_bar", "joint_bar_25"):
        config = load_dpgc(dpgc_dir() / f"{name}.json", domain_path(name))
        assert config.domain_name == "joint_bar"
        assert config.problem_prefix == name
        assert len(config.constant_init) == 3 + 6 + 24 + 6  # link-before, affected, angle-before, connected
        assert not config.allow_trivial and config.require_solvable
    assert schema()["$schema"].endswith("2020-12/schema")


def test_toy_config_compiles_its_features():
    config = load_dpgc(FIXTURES / "toy.json", TOY_DOMAIN)
    assert config.objects_pools["balls"].names == ("ball10", "ball15", "ball20", "ball25", "ball30", "ball35")
    assert config.objects_pools["rooms"].count == (3, 5)
    assert config.object_types["red"] == "box"  # declared with its most specific type
    tags = [(a.pool, a.tag, a.offset) for a in config.predicates_pools["boxed"].predicates[1].args]
    assert tags == [("line_balls", "p", -1), ("line_balls", "p", 1)]
    assert config.init_state.mutex_groups[1][1] == (0.5, 0.5)  # missing probabilities: uniform
    assert config.constant_init == (("adj", "hall", "room1"), ("lit", "hall"))


def test_config_given_as_dict_and_domain_as_task():
    from gideon_cd.data.dpgc import load_domain

    domain = load_domain(TOY_DOMAIN)
    config = load_dpgc(copy.deepcopy(TOY), domain)
    assert config.file == "<dpgc>" and len(config.sha256) == 64
    bad = copy.deepcopy(TOY)
    bad["predicates_pools"]["marks"]["marked"]["args"] = ["rooms"]
    with pytest.raises(ConfigError, match="type room, but argument 1 of 'marked' must be of type thing"):
        load_dpgc(bad, domain)
