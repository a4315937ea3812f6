"""``kill -9`` of the pipeline's parent process alone: its workers end with it, and the plain rerun resumes at once.

The rerun has to find the dataset's lock free although the parent never released it, and
it has to produce the dataset an uninterrupted run produces, byte for byte.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import psutil
import pytest

from gideon_cd.data.storage import exclusive_lock
from gideon_cd.errors import GideonError

_HOLDER = textwrap.dedent(
    """
    import os, sys, time
    from gideon_cd.data.storage import exclusive_lock

    with exclusive_lock(sys.argv[1], "busy"):
        child = os.fork()  # inherits the open lock file, as a worker pool does
        if child == 0:
            time.sleep(60)
            os._exit(0)
        print(child, flush=True)
        time.sleep(60)
    """
)


def _end(pids: list[int]) -> None:
    """Kill the processes a test started that may still run (by pid), and reap them."""
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def test_lock_dies_with_its_owner_not_with_its_children(tmp_path):
    lock = tmp_path / "logs" / "lock"
    holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(lock)], stdout=subprocess.PIPE, text=True)
    child = int(holder.stdout.readline())
    try:
        with pytest.raises(GideonError, match=rf"another run is here \(process {holder.pid}\)") as caught:
            with exclusive_lock(lock, "another run is here", names=tmp_path):
                pass
        assert caught.value.file == str(tmp_path)
        holder.send_signal(signal.SIGKILL)
        holder.wait()
        assert psutil.pid_exists(child), "the forked child should still hold the lock file open"
        with exclusive_lock(lock, "another run is here"):  # free at once, with no manual step
            assert lock.read_text() == f"{os.getpid()}\n"
    finally:
        _end([holder.pid, child])
        holder.wait()


_TRY = textwrap.dedent(
    """
    import sys
    from gideon_cd.data.storage import exclusive_lock
    from gideon_cd.errors import GideonError

    try:
        with exclusive_lock(sys.argv[1], "busy"):
            print("free")
    except GideonError as exc:
        print(exc)
    """
)


def test_a_second_lock_in_the_same_process_is_refused_and_the_first_kept(tmp_path):
    """Record locks do not exclude their own process, and closing a handle on the file would drop them."""
    lock = tmp_path / "lock"
    with exclusive_lock(lock, "another run is here"):
        with pytest.raises(GideonError, match=rf"another run is here \(this process, {os.getpid()}\)"):
            with exclusive_lock(tmp_path / "." / "lock", "another run is here"):
                pass
        other = subprocess.run([sys.executable, "-c", _TRY, str(lock)], capture_output=True, text=True, timeout=60)
        assert other.stdout.strip() == f"{lock}: busy (process {os.getpid()})", other.stderr
    with exclusive_lock(lock, "another run is here"):  # released on leaving the block
        pass


def _command(out: Path) -> list[str]:
    return [
        *(sys.executable, "-m", "gideon_cd.cli", "pipeline", "blocksworld", "--total", "30"),
        *("--out", str(out), "--planner", "builtin", "--workers", "2", "--quiet"),
    ]


def _journal(out: Path) -> list[dict]:
    path = out / "logs" / "journal.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.is_file() else []


def _wait_for_entries(proc: subprocess.Popen, out: Path, count: int, timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while len(_journal(out)) < count:
        assert proc.poll() is None, "the run ended before it could be killed"
        assert time.monotonic() < deadline, "the run wrote no journal entries"
        time.sleep(0.02)


@pytest.mark.slow  # two 30-problem runs and a rerun on 2 workers: 4-15 s on 2 cores, by load
def test_rerun_after_kill_of_the_parent_alone_gives_the_uninterrupted_dataset(tmp_path):
    killed, whole = tmp_path / "killed", tmp_path / "whole"
    proc = subprocess.Popen(_command(killed), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    workers: list[psutil.Process] = []
    try:
        _wait_for_entries(proc, killed, 4)
        workers = psutil.Process(proc.pid).children()
        assert len(workers) == 2
        proc.send_signal(signal.SIGKILL)  # the parent only: its workers are left to end by themselves
        proc.wait()
        kept = _journal(killed)
        assert len(kept) < 30, "the run finished before the kill"
        gone, alive = psutil.wait_procs(workers, timeout=5)
        assert not alive, f"workers {[p.pid for p in alive]} outlived their parent"
    finally:
        _end([p.pid for p in workers])
    rerun = subprocess.run(_command(killed), capture_output=True, text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    assert subprocess.run(_command(whole), capture_output=True, timeout=120).returncode == 0

    entries = _journal(killed)
    indices = [e["index"] for e in entries]
    assert len(indices) == len(set(indices)), "a problem was journaled twice"
    assert sorted(indices) == list(range(1, max(indices) + 1)), "a gap in the generator indices"
    assert entries[: len(kept)] == kept, "the rerun changed what the killed run had journaled"
    assert len({e["key"] for e in entries}) == len(entries), "a problem was drawn twice"
    for name in ("train.json", "val.json", "test.json", "dataset_info.json"):
        assert (killed / "dataset" / name).read_bytes() == (whole / "dataset" / name).read_bytes(), name
    splits = [json.loads((killed / "dataset" / f"{s}.json").read_text()) for s in ("train", "val", "test")]
    assert [len(s) for s in splits] == [24, 3, 3]
    assert not list(killed.rglob("*.tmp")), "a temporary file was left behind"
