"""``--executor ray`` for real, on a local Ray the test starts: the same dataset as the process pool, even
when a Ray worker process is killed mid-task.

Starting Ray takes several seconds, so one test does both runs on one Ray: under ``pytest -n 2`` two
tests could land on two workers and start two. The process-pool dataset both runs are compared with is
built first, before Ray's threads exist in this process, since that pool forks it.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest
import ray

from gideon_cd.data.pipeline import PipelineOptions, parse_spec, run_pipeline

pytestmark = pytest.mark.slow  # a Ray start (6-10 s) and three 30-problem runs: 20-36 s on 2 cores, by load

_TOTAL = 30
_FILES = ("train.json", "val.json", "test.json", "dataset_info.json")


def _options(out: Path, executor: str) -> PipelineOptions:
    return PipelineOptions(
        specs=[parse_spec("blocksworld")],
        out=out,
        total=_TOTAL,
        planner="builtin",
        workers=2,
        executor=executor,
        progress=False,
    )


def _dataset(out: Path) -> dict[str, bytes]:
    return {name: (out / "dataset" / name).read_bytes() for name in _FILES}


def _journal(out: Path) -> list[dict]:
    path = out / "logs" / "journal.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.is_file() else []


def _process_pool_dataset(out: Path) -> dict[str, bytes]:
    run_pipeline(_options(out, "process"))
    return _dataset(out)


def _run_cli_on_ray(out: Path, address: str) -> None:
    """``gideon-cd pipeline --executor ray --ray-address`` as a user runs it against a running cluster."""
    command = [
        *(sys.executable, "-m", "gideon_cd.cli", "pipeline", "blocksworld", "--total", str(_TOTAL)),
        *("--out", str(out), "--planner", "builtin", "--workers", "2", "--quiet"),
        *("--executor", "ray", "--ray-address", address),
    ]
    done = subprocess.run(command, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-3000:]


def _ray_workers_solving() -> list[psutil.Process]:
    """This test's Ray worker processes (Ray's are children of this process) running a solve job now."""
    found = []
    for process in psutil.Process().children(recursive=True):
        try:
            title = process.cmdline()
        except psutil.Error:  # ended meanwhile
            continue
        if title and title[0].startswith("ray::solve_job"):
            found.append(process)
    return found


def _kill_one_worker_mid_task(out: Path, killed: list[int], stop: threading.Event) -> None:
    """Once the run has journaled a few problems, SIGKILL the first Ray worker caught solving one."""
    while not stop.is_set() and len(_journal(out)) < 3:
        time.sleep(0.01)
    while not stop.is_set():
        for process in _ray_workers_solving():
            try:
                process.kill()
            except psutil.NoSuchProcess:
                continue
            killed.append(process.pid)
            return
        time.sleep(0.002)


def _run_killing_one_worker(out: Path) -> tuple[dict, list[int]]:
    """The pipeline in this process on the running Ray, while a thread kills one worker mid-task."""
    killed: list[int] = []
    stop = threading.Event()
    killer = threading.Thread(target=_kill_one_worker_mid_task, args=(out, killed, stop), daemon=True)
    killer.start()
    try:
        manifest = run_pipeline(_options(out, "ray"))
    finally:
        stop.set()
        killer.join()
    return manifest, killed


def test_ray_gives_the_process_pool_dataset_even_when_a_worker_is_killed(tmp_path):
    expected = _process_pool_dataset(tmp_path / "process")
    ray.init(num_cpus=2, object_store_memory=80 * 1024 * 1024, include_dashboard=False, log_to_driver=False)
    try:
        _run_cli_on_ray(tmp_path / "cli", ray.get_runtime_context().gcs_address)
        assert _dataset(tmp_path / "cli") == expected
        manifest, killed = _run_killing_one_worker(tmp_path / "killed")
    finally:
        ray.shutdown()
    assert killed, "no Ray worker was caught mid-task before the run ended"
    entries = _journal(tmp_path / "killed")
    assert [e for e in entries if e["status"] != "solved"] == [], "the killed worker's job was journaled as failed"
    indices = [e["index"] for e in entries]
    assert len(indices) == len(set(indices)), "a problem was journaled twice"
    assert sorted(indices) == list(range(1, max(indices) + 1)), "a gap in the generator indices"
    assert manifest["counts"]["blocksworld"]["used"] == _TOTAL
    assert manifest["splits"] == {"train": 24, "val": 3, "test": 3}
    assert _dataset(tmp_path / "killed") == expected
