"""Dataset format: exact split sizes (the rounding rule), balanced allocation, streamed JSON, journal."""

from __future__ import annotations

import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gideon_cd.data.dataset import (
    allocate,
    dataset_info,
    largest_remainder,
    parse_split,
    record,
    split_sizes,
    write_json_list,
)
from gideon_cd.data.storage import JsonLines, atomic_directory, atomic_write_text, atomic_writer
from gideon_cd.errors import ConfigError, GideonError


@pytest.mark.parametrize(
    "n,fractions,expected",
    [
        (40, (0.8, 0.1, 0.1), [32, 4, 4]),
        (10, (0.8, 0.1, 0.1), [8, 1, 1]),
        (7, (0.8, 0.1, 0.1), [5, 1, 1]),
        (3, (0.8, 0.1, 0.1), [3, 0, 0]),
        (5, (1 / 3, 1 / 3, 1 / 3), [2, 2, 1]),
        (0, (0.8, 0.1, 0.1), [0, 0, 0]),
    ],
)
def test_split_sizes_largest_remainder(n, fractions, expected):
    assert split_sizes(n, fractions) == expected


@given(
    st.integers(0, 5000),
    st.lists(st.integers(0, 100), min_size=3, max_size=3).filter(lambda w: sum(w) > 0),
)
def test_split_sizes_sum_to_n_and_stay_within_one_of_exact(n, weights):
    fractions = [w / sum(weights) for w in weights]
    sizes = split_sizes(n, fractions)
    assert sum(sizes) == n
    assert all(abs(s - n * f) < 1 for s, f in zip(sizes, fractions))


@given(st.lists(st.integers(1, 300), min_size=1, max_size=5))
def test_allocate_is_exact_and_balances_held_out_splits(quotas_list):
    quotas = {f"d{i}": q for i, q in enumerate(quotas_list)}
    total = sum(quotas.values())
    try:
        table = allocate(quotas, (0.8, 0.1, 0.1))
    except ConfigError:
        return  # a tiny quota next to big ones cannot hold its held-out share
    overall = split_sizes(total, (0.8, 0.1, 0.1))
    for s in range(3):
        assert sum(row[s] for row in table.values()) == overall[s]
    for name, row in table.items():
        assert sum(row) == quotas[name] and min(row) >= 0
        for s in (1, 2):  # within one of the proportional share
            assert abs(row[s] - overall[s] * quotas[name] / total) < 1


def test_allocate_rotates_ties_between_val_and_test():
    assert allocate({"a": 15, "b": 15}) == {"a": [12, 2, 1], "b": [12, 1, 2]}
    assert allocate({"a": 20, "b": 20}) == {"a": [16, 2, 2], "b": [16, 2, 2]}


def test_largest_remainder_ties_start():
    assert largest_remainder(1, [1, 1]) == [1, 0]
    assert largest_remainder(1, [1, 1], start=1) == [0, 1]


@pytest.mark.parametrize("text", ["0.8,0.2", "a,b,c", "0.5,0.5,0.5", "-0.1,0.6,0.5"])
def test_parse_split_rejects_bad_fractions(text):
    with pytest.raises(ConfigError):
        parse_split(text)


def test_write_json_list_streams_valid_json(tmp_path):
    path = tmp_path / "out.json"
    n = write_json_list(path, (record("d", "dom", f"prob {i}", "(a)\n", f"k{i}") for i in range(3)))
    data = json.loads(path.read_text())
    assert n == 3 and [r["input"] for r in data] == ["prob 0", "prob 1", "prob 2"]
    assert set(data[0]) == {"instruction", "input", "output", "domain", "id"}
    assert write_json_list(tmp_path / "empty.json", iter(())) == 0
    assert json.loads((tmp_path / "empty.json").read_text()) == []


def test_write_json_list_leaves_old_file_on_error(tmp_path):
    path = tmp_path / "out.json"
    atomic_write_text(path, "[]\n")

    def broken():
        yield record("d", "x", "y", "z", "k")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        write_json_list(path, broken())
    assert path.read_text() == "[]\n"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_dataset_info_is_llama_factory_alpaca():
    info = dataset_info()
    assert set(info) == {"gideon_train", "gideon_val", "gideon_test"}
    entry = info["gideon_train"]
    assert entry["file_name"] == "train.json"
    assert entry["columns"] == {"prompt": "instruction", "query": "input", "response": "output"}


def test_journal_skips_and_cuts_a_torn_last_line(tmp_path):
    journal = JsonLines(tmp_path / "j.jsonl")
    journal.append({"i": 1})
    journal.close()
    with (tmp_path / "j.jsonl").open("a") as handle:
        handle.write('{"i": 2, "trunc')  # what a kill -9 mid-write leaves
    assert list(JsonLines(tmp_path / "j.jsonl").entries()) == [{"i": 1}]
    journal = JsonLines(tmp_path / "j.jsonl")
    journal.append({"i": 3})
    journal.close()
    assert list(JsonLines(tmp_path / "j.jsonl").entries()) == [{"i": 1}, {"i": 3}]


def test_json_lines_strict_reading_names_the_bad_line(tmp_path):
    path = tmp_path / "log.jsonl"
    path.write_text('{"i": 1}\nnot json\n{"i": 3}\n[4]\n{"i": 5')
    log = JsonLines(path)
    assert list(log.entries()) == [{"i": 1}, {"i": 3}] and log.torn  # the torn last line is left out
    with pytest.raises(GideonError) as info:
        list(log.read(strict=True))
    assert (info.value.file, info.value.line) == (str(path), 2)
    assert log.cut_torn_tail() and path.read_text().endswith("[4]\n") and not log.cut_torn_tail()


def test_atomic_writers_leave_the_old_version_on_error(tmp_path):
    path = tmp_path / "figure.png"
    with atomic_writer(path, binary=True) as handle:
        handle.write(b"\x89PNG one")
    with pytest.raises(RuntimeError), atomic_writer(path, binary=True) as handle:
        handle.write(b"half")
        raise RuntimeError("disk full")
    assert path.read_bytes() == b"\x89PNG one"
    folder = tmp_path / "model"
    with atomic_directory(folder) as tmp:
        (tmp / "weights").write_text("1")
    with pytest.raises(RuntimeError), atomic_directory(folder) as tmp:
        (tmp / "weights").write_text("2")
        raise RuntimeError("killed")
    assert (folder / "weights").read_text() == "1"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["figure.png", "model"]  # no temporaries left
