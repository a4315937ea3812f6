"""Crash-safe files: the exclusive lock (held, refused, freed by its owner's death), leftover temporaries,
JSON writes and file hashes.

The atomic writers and the JSON-lines log are checked in ``tests/data/test_dataset.py``.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys

import pytest

from gideon_cd.data.storage import (
    atomic_write_json,
    atomic_writer,
    exclusive_lock,
    file_sha256,
    remove_temporaries,
)
from gideon_cd.errors import GideonError

HOLD = """
import sys, time
from gideon_cd.data.storage import exclusive_lock
with exclusive_lock(sys.argv[1], "busy"):
    print("held", flush=True)
    time.sleep(60)
"""


def test_a_lock_refuses_a_second_holder_in_this_process_and_is_free_after(tmp_path):
    lock = tmp_path / "logs" / "lock"
    with exclusive_lock(lock, "another run is writing this", names=tmp_path):
        assert lock.read_text() == f"{os.getpid()}\n"
        with pytest.raises(GideonError) as err, exclusive_lock(lock, "another run is writing this", names=tmp_path):
            pass
        assert err.value.file == str(tmp_path) and f"(this process, {os.getpid()})" in err.value.message
    with exclusive_lock(lock, "busy"):  # released: taken again at once
        pass


def test_a_lock_held_by_another_process_names_it_and_dies_with_it(tmp_path):
    lock = tmp_path / "lock"
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(lock)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "held\n"
        with pytest.raises(GideonError) as err, exclusive_lock(lock, "busy"):
            pass
        assert err.value.message == f"busy (process {holder.pid})" and err.value.file == str(lock)
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=30)
        holder.stdout.close()
    with exclusive_lock(lock, "busy"):  # no stale lock to remove by hand after kill -9
        assert lock.read_text() == f"{os.getpid()}\n"


def test_temporaries_a_kill_left_are_removed_and_nothing_else(tmp_path):
    (tmp_path / "keep.json").write_text("{}")
    (tmp_path / ".hidden").write_text("mine")
    with pytest.raises(KeyboardInterrupt), atomic_writer(tmp_path / "a.json") as handle:
        handle.write("{")
        raise KeyboardInterrupt  # an interrupted write cleans up after itself...
    (tmp_path / ".a.json.x1y2.tmp").write_text("{")  # ...a kill -9 does not: these are what it leaves
    (tmp_path / ".model.z9.tmp").mkdir()
    (tmp_path / ".model.z9.tmp" / "weights").write_text("1")
    remove_temporaries(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".hidden", "keep.json"]


def test_json_is_written_indented_with_a_final_newline_and_files_hash_by_their_bytes(tmp_path):
    path = tmp_path / "sub" / "manifest.json"
    atomic_write_json(path, {"b": [1, 2], "a": "é"})
    text = path.read_text(encoding="utf-8")
    assert text.endswith("}\n") and json.loads(text) == {"b": [1, 2], "a": "é"} and '\n  "b": [\n' in text
    big = tmp_path / "weights.bin"
    big.write_bytes(os.urandom(3 << 20 | 5))  # over several read blocks
    assert file_sha256(big) == hashlib.sha256(big.read_bytes()).hexdigest()
