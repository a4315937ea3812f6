"""Crash-safe files: atomic replacement and an append-only, fsynced JSON-lines journal.

A file written with :func:`atomic_write_text` is either its old or its new
version, never half of one (temporary name in the same folder, fsync, rename).
The :class:`Journal` is the source of truth of long jobs: one JSON line per
finished item, flushed and fsynced before the job moves on, so a ``kill -9``
loses at most the line being written; a torn last line is ignored on reading
and cut off before the next append.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


def atomic_write_text(path: Path, text: str) -> None:
    """Replace ``path`` with ``text`` atomically (fsync, then rename over the old file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class AtomicWriter:
    """Context manager that streams text into a temporary file and renames it over ``path`` on success."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, self._tmp = tempfile.mkstemp(prefix="." + self.path.name + ".", suffix=".tmp", dir=self.path.parent)
        self.handle = os.fdopen(fd, "w", encoding="utf-8")

    def __enter__(self):
        return self.handle

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.handle.flush()
            os.fsync(self.handle.fileno())
            self.handle.close()
            os.replace(self._tmp, self.path)
        else:
            self.handle.close()
            Path(self._tmp).unlink(missing_ok=True)


class Journal:
    """Append-only JSON-lines file of finished items."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._handle = None

    def entries(self) -> Iterator[dict]:
        """Every complete entry, in order; a torn or unparsable line is skipped."""
        if not self.path.is_file():
            return
        with self.path.open("r", encoding="utf-8") as handle:
            for line in handle:
                if not line.endswith("\n"):
                    return
                try:
                    entry = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if isinstance(entry, dict):
                    yield entry

    def _open(self):
        if self._handle is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if self.path.is_file():
                data = self.path.read_bytes()
                if data and not data.endswith(b"\n"):  # a torn last line from a kill: cut it off
                    with self.path.open("r+b") as handle:
                        handle.truncate(data.rfind(b"\n") + 1)
            self._handle = self.path.open("a", encoding="utf-8")
        return self._handle

    def append(self, entry: dict) -> None:
        handle = self._open()
        handle.write(json.dumps(entry, sort_keys=True) + "\n")
        handle.flush()
        os.fsync(handle.fileno())

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None
