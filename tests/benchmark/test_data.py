"""A benchmark's test split: ids, reference lengths, sizes, and the bad splits refused before anything runs."""

from __future__ import annotations

import hashlib
import json

import pytest

from gideon_cd.benchmark.data import load_split, problem_id
from gideon_cd.errors import GideonError
from gideon_cd.pddl.plan_text import read_plan
from gideon_cd.resources import domain_path
from tests.helpers.paths import CORE_FIXTURES

BLOCKS = domain_path("blocksworld")
EXAMPLES = sorted(BLOCKS.parent.glob("examples/*.pddl"))


def record(problem, output: str | None = None, **extra) -> dict:
    plan = output if output is not None else "".join(f"{a}\n" for a in read_plan(problem.with_suffix(".plan")).actions)
    return {"instruction": BLOCKS.read_text(), "input": problem.read_text(), "output": plan, **extra}


def write(tmp_path, records) -> str:
    path = tmp_path / "test.json"
    path.write_text(json.dumps(records))
    return str(path)


def test_records_become_loaded_problems_with_their_reference_length(tmp_path):
    first, second = EXAMPLES[:2]
    split = write(tmp_path, [record(first, id="a", domain="bw"), record(second)])
    one, two = load_split(split)
    assert (one.id, one.domain) == ("a", "bw")
    assert two.domain == "blocksworld"  # no "domain": the domain's own name
    assert two.id == problem_id(record(second)) and len(two.id) == 16
    assert one.reference_steps == len(read_plan(first.with_suffix(".plan")).actions)
    assert one.task.domain_name == "blocksworld" and one.problem_text == first.read_text()
    assert one.size == len(one.task.objects)  # blocksworld has no constants
    assert [p.id for p in load_split(split, limit=1)] == ["a"]


def test_an_id_is_stable_and_depends_on_both_texts():
    a = {"instruction": "(domain)", "input": "(problem)"}
    # a hash of the texts, the same in every process: results are resumed by it
    assert problem_id(a) == hashlib.sha256(b"(domain)\0(problem)").hexdigest()[:16]
    assert problem_id(a) != problem_id({**a, "input": "(problem2)"})
    assert problem_id(a) != problem_id({"instruction": "(domain)(problem)", "input": ""})  # the separator counts
    assert problem_id({**a, "id": "mine"}) == "mine" and problem_id({**a, "id": ""}) == problem_id(a)


def test_an_output_that_is_no_plan_has_no_reference_length(tmp_path):
    split = write(tmp_path, [record(EXAMPLES[0], output=""), record(EXAMPLES[1], output="move it all\n")])
    assert [p.reference_steps for p in load_split(split)] == [None, None]


def test_size_leaves_out_the_domains_constants(tmp_path):
    adl = {
        "instruction": (CORE_FIXTURES / "adl.pddl").read_text(),
        "input": (CORE_FIXTURES / "adl-p1.pddl").read_text(),
        "output": "",
    }
    (problem,) = load_split(write(tmp_path, [adl]))
    assert len(problem.task.domain_constants) == 2
    assert problem.size == 4  # kitchen, vault, k1, crate; not hall and master


@pytest.mark.parametrize(
    "records, message, json_path",
    [
        ([], "the split has no records", "$"),
        ("same id", "duplicate problem (same id as $[0])", "$[1]"),
        ("same text", "duplicate problem (same id as $[0])", "$[1]"),
    ],
)
def test_empty_splits_and_duplicates_are_refused_with_the_json_path(tmp_path, records, message, json_path):
    if records == "same id":
        records = [record(EXAMPLES[0], id="x"), record(EXAMPLES[1], id="x")]
    elif records == "same text":
        records = [record(EXAMPLES[0]), record(EXAMPLES[0])]
    split = write(tmp_path, records)
    with pytest.raises(GideonError) as err:
        load_split(split)
    assert err.value.message == message and err.value.json_path == json_path and err.value.file == split
