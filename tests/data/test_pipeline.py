"""The dataset pipeline end to end, with real planners: quotas, failures, resume after kill -9, --add, leaks."""

from __future__ import annotations

import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gideon_cd.data.pipeline import PipelineOptions, domain_quotas, parse_spec, run_pipeline
from gideon_cd.errors import ConfigError, GideonError
from gideon_cd.pddl.validate import validate_text
from gideon_cd.planners import BuiltinPlanner, PlanFailure, register_planner
from gideon_cd.resources import domain_path, dpgc_dir


class FlakyPlanner(BuiltinPlanner):
    """The builtin planner, except that it fails on about a third of the problems, always the same ones."""

    name = "flaky"

    def _plan(self, task, time_limit, memory_limit_mb, stats):
        digest = hashlib.sha256(task.problem_text.encode()).digest()[0]
        if digest % 3 == 0:
            raise PlanFailure(("timeout", "crash", "memory")[digest % 9 // 3], "injected failure")
        return super()._plan(task, time_limit, memory_limit_mb, stats)


register_planner("flaky", FlakyPlanner)


def _options(out: Path, *specs: str, **kw) -> PipelineOptions:
    kw.setdefault("planner", "builtin")
    kw.setdefault("workers", 2)
    kw.setdefault("progress", False)
    kw.setdefault("time_limit", 30.0)
    return PipelineOptions(specs=[parse_spec(s) for s in specs], out=out, **kw)


def _splits(out: Path) -> dict[str, list[dict]]:
    return {s: json.loads((out / "dataset" / f"{s}.json").read_text()) for s in ("train", "val", "test")}


def _check_dataset(out: Path, sizes: tuple[int, int, int]) -> dict[str, list[dict]]:
    splits = _splits(out)
    assert tuple(len(splits[s]) for s in ("train", "val", "test")) == sizes
    ids = [r["id"] for recs in splits.values() for r in recs]
    assert len(ids) == len(set(ids)), "a problem appears twice (or in two splits)"
    for records in splits.values():
        for r in records:
            assert set(r) == {"instruction", "input", "output", "domain", "id"}
            assert (out / r["domain"] / "problems").is_dir()
    return splits


@pytest.mark.slow  # 10 problems solved twice over: 4-6 s on 2 cores
def test_single_domain_layout_records_and_manifest(tmp_path):
    out = tmp_path / "ds"
    manifest = run_pipeline(_options(out, "joint_bar", total=10))
    splits = _check_dataset(out, (8, 1, 1))
    record = splits["val"][0]
    assert record["domain"] == "joint_bar" and record["instruction"].startswith("(define (domain joint_bar)")
    assert validate_text(record["instruction"], record["input"], record["output"]).valid
    assert all(validate_text(r["instruction"], r["input"], r["output"]).valid for r in splits["train"])
    assert len(list((out / "joint_bar" / "problems").glob("*.pddl"))) >= 10
    assert len(list((out / "joint_bar" / "plans").glob("*.plan"))) >= 10
    info = json.loads((out / "dataset" / "dataset_info.json").read_text())
    assert info["gideon_train"]["file_name"] == "train.json"
    assert manifest["splits"] == {"train": 8, "val": 1, "test": 1}
    assert manifest["planner"] == "builtin"
    entry = manifest["domains"][0]
    for key, path in (("domain_sha256", domain_path("joint_bar")), ("config_sha256", dpgc_dir() / "joint_bar.json")):
        assert entry[key] == hashlib.sha256(path.read_bytes()).hexdigest(), key
    assert manifest["counts"]["joint_bar"]["used"] == 10
    assert (out / "logs" / "journal.jsonl").is_file()
    # rerunning the finished command does nothing and changes nothing
    before = {s: [r["id"] for r in recs] for s, recs in splits.items()}
    journal = (out / "logs" / "journal.jsonl").read_text()
    again = run_pipeline(_options(out, "joint_bar", total=10))
    assert {s: [r["id"] for r in recs] for s, recs in _splits(out).items()} == before
    assert (out / "logs" / "journal.jsonl").read_text() == journal, "the finished rerun solved more problems"
    assert again["runs"][-1]["attempted"] == 0 and again["counts"] == manifest["counts"]


@pytest.mark.slow  # 10+ problems solved with failures: 4-6 s on 2 cores
def test_quotas_are_met_despite_planner_failures(tmp_path):
    out = tmp_path / "ds"
    manifest = run_pipeline(_options(out, "joint_bar", total=10, planner="flaky"))
    _check_dataset(out, (8, 1, 1))
    counts = manifest["counts"]["joint_bar"]
    assert counts["used"] == 10 and sum(counts["failures"].values()) >= 1
    assert counts["attempted"] == counts["solved"] + sum(counts["failures"].values())
    log = (out / "logs" / "pipeline.log").read_text()
    assert "injected failure" in log
    assert all(f["message"] == "injected failure" for f in manifest["failures"])


@pytest.mark.slow  # 20 problems solved: about 5 s on 2 cores
def test_multi_domain_balance_and_no_leakage(tmp_path):
    out = tmp_path / "ds"
    run_pipeline(_options(out, "joint_bar", "joint_bar_25", total=20))
    splits = _check_dataset(out, (16, 2, 2))
    for split in ("val", "test"):
        assert sorted(r["domain"] for r in splits[split]) == ["joint_bar", "joint_bar_25"]
    assert sorted(r["domain"] for r in splits["train"]).count("joint_bar") == 8
    keys = {s: {r["id"] for r in recs} for s, recs in splits.items()}
    assert not (keys["train"] & keys["val"] or keys["train"] & keys["test"] or keys["val"] & keys["test"])
    # identity is the problem, not the file name: inputs are unique too
    inputs = [r["input"].split("\n", 1)[1] for recs in splits.values() for r in recs]
    assert len(set(inputs)) == len(inputs)


@pytest.mark.slow  # 20 problems solved and three reruns: 5-6 s on 2 cores
def test_add_grows_without_moving_held_out_items(tmp_path):
    out = tmp_path / "ds"
    run_pipeline(_options(out, "joint_bar", total=10))
    first = {s: {r["id"] for r in recs} for s, recs in _splits(out).items()}
    manifest = run_pipeline(_options(out, "joint_bar", add=10))
    second = {s: {r["id"] for r in recs} for s, recs in _check_dataset(out, (16, 2, 2)).items()}
    for split in ("train", "val", "test"):
        assert first[split] <= second[split]
    assert [b["kind"] for b in manifest["batches"]] == ["total", "add"]
    # the original command still resumes as a no-op, a different total is refused
    run_pipeline(_options(out, "joint_bar", total=10))
    _check_dataset(out, (16, 2, 2))
    with pytest.raises(ConfigError, match="--add"):
        run_pipeline(_options(out, "joint_bar", total=12))


def test_changed_domain_counts_are_refused_not_resumed(tmp_path):
    """``NAME=COUNT`` that differs from the dataset's own count names both instead of resuming to the old one."""
    out = tmp_path / "ds"
    run_pipeline(_options(out, "joint_bar=3", workers=1))
    run_pipeline(_options(out, "joint_bar=3", workers=1))  # the same command resumes, a no-op
    before = _splits(out)
    with pytest.raises(ConfigError, match=r"built with joint_bar=3, not joint_bar=2.*--add"):
        run_pipeline(_options(out, "joint_bar=2", workers=1))
    assert _splits(out) == before
    with pytest.raises(ConfigError, match=r"quotas add up to 3, but --add is 2 \(with --add"):
        run_pipeline(_options(out, "joint_bar=3", add=2, workers=1))  # the flag the user gave, not --total
    assert _splits(out) == before


def test_changed_settings_are_refused(tmp_path):
    out = tmp_path / "ds"
    run_pipeline(_options(out, "joint_bar", total=3, workers=1))
    with pytest.raises(ConfigError, match="seed"):
        run_pipeline(_options(out, "joint_bar", total=3, seed=5))
    with pytest.raises(ConfigError, match="planner"):
        run_pipeline(_options(out, "joint_bar", total=3, planner="flaky"))


def test_spec_parsing_and_quotas(tmp_path):
    spec = parse_spec("joint_bar=7")
    assert spec.name == "joint_bar" and spec.count == 7
    assert spec.domain_file.name == "domain.pddl" and spec.config_file.name == "joint_bar.json"
    explicit = parse_spec(f"{spec.domain_file}:{spec.config_file}")
    assert explicit.name == "joint_bar" and explicit.count is None
    a, b = parse_spec("joint_bar"), parse_spec("joint_bar_25=4")
    assert domain_quotas([a, b], 10) == {"joint_bar": 6, "joint_bar_25": 4}
    assert domain_quotas([parse_spec("joint_bar"), parse_spec("joint_bar_25")], 11) == {
        "joint_bar": 6,
        "joint_bar_25": 5,
    }
    with pytest.raises(ConfigError, match="--total"):
        domain_quotas([a], None)
    with pytest.raises(ConfigError, match="add up"):
        domain_quotas([parse_spec("joint_bar=3")], 5)
    with pytest.raises(ConfigError, match="unknown domain"):
        parse_spec("no_such_domain")
    with pytest.raises(ConfigError, match="not found"):
        parse_spec(f"{tmp_path}/missing.pddl:{spec.config_file}")
    with pytest.raises(ConfigError, match="quota"):
        parse_spec("joint_bar=many")


def test_bad_config_fails_before_any_work(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"not": "a dpgc"}')
    spec = parse_spec("joint_bar")
    with pytest.raises(GideonError):
        run_pipeline(_options(tmp_path / "ds", f"{spec.domain_file}:{bad}", total=2))
    assert not (tmp_path / "ds").exists()


def _cli(out: Path, total: int) -> list[str]:
    return [sys.executable, "-m", "gideon_cd.cli", "pipeline", "joint_bar", "--total", str(total), "--out", str(out)]


@pytest.mark.slow  # a subprocess run, a kill and a rerun: 5-7 s on 2 cores
@pytest.mark.parametrize("seed", [1, 2])
def test_resume_after_kill_at_a_random_point(tmp_path, seed):
    """SIGKILL the whole pipeline (main process and workers) mid-run, rerun, and get exact quotas."""
    out = tmp_path / "ds"
    args = [*_cli(out, 10), "--planner", "builtin", "--workers", "2", "--quiet"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    journal = out / "logs" / "journal.jsonl"
    rng = random.Random(seed)
    target = rng.randint(1, 6)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if journal.is_file() and journal.read_text().count("\n") >= target:
            break
        time.sleep(0.05)
    time.sleep(rng.random() * 0.5)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    splits = _check_dataset(out, (8, 1, 1))
    for recs in splits.values():
        for r in recs:
            assert validate_text(r["instruction"], r["input"], r["output"]).valid
    entries = [json.loads(line) for line in journal.read_text().splitlines()]
    indices = [e["index"] for e in entries]
    assert len(indices) == len(set(indices)), "a problem was solved twice"
    assert sorted(indices) == list(range(1, max(indices) + 1)), "a gap in the generator indices"
    assert not list(out.rglob("*.tmp")), "a temporary file was left behind"
