"""Crash-safe files, defined once for the package: atomic replacement and append-only JSON-lines logs.

A file written with :func:`atomic_write_text` or :func:`atomic_writer` (or a
folder with :func:`atomic_directory`) is either its old or its new version,
never half of one: the content goes to a temporary name in the same folder
(``.<name>.<random>.tmp``), is fsynced, then renamed over the target.

A :class:`JsonLines` log is the source of truth of long jobs (the pipeline's
journal, the benchmark's results, the training log): one JSON value per line,
flushed and fsynced before :meth:`JsonLines.append` returns, so a ``kill -9``
loses at most the line being written. A torn last line (no newline) is left out
on reading and cut off before the next append.

:func:`exclusive_lock` keeps two processes from writing the same output at once,
with a lock that dies with its owner (a rerun after ``kill -9`` never finds it held).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shutil
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from gideon_cd.errors import GideonError

TEMPORARY_SUFFIX = ".tmp"
"""Every temporary file or folder here is ``.<target name>.<random>.tmp`` beside its target."""


def update_digest(digest: Any, path: str | os.PathLike) -> None:
    """Feed a file's bytes to ``digest`` (a ``hashlib`` object) in blocks: large weights never sit in memory."""
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)


def file_sha256(path: str | os.PathLike) -> str:
    """The sha256 of a file's bytes, hex: how manifests and benchmark results identify their inputs."""
    digest = hashlib.sha256()
    update_digest(digest, path)
    return digest.hexdigest()


def _temporary_name(path: Path) -> str:
    return "." + path.name + "."


@contextlib.contextmanager
def atomic_writer(path: str | os.PathLike, *, binary: bool = False) -> Iterator[IO]:
    """A handle to write ``path``'s new content into; on success it replaces ``path`` atomically.

    On an exception the old file (if any) is left as it was and the temporary one removed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=_temporary_name(path), suffix=TEMPORARY_SUFFIX, dir=path.parent)
    try:
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Replace ``path`` with ``text`` (UTF-8) atomically."""
    with atomic_writer(path) as handle:
        handle.write(text)


def atomic_write_json(path: str | os.PathLike, value: Any) -> None:
    """Replace ``path`` with ``value`` as indented JSON (and a final newline) atomically."""
    atomic_write_text(path, json.dumps(value, indent=2) + "\n")


def remove_temporaries(folder: str | os.PathLike) -> None:
    """Delete the temporary files a kill left in ``folder`` mid-write (they never became a target)."""
    for tmp in Path(folder).glob("." + "*" + TEMPORARY_SUFFIX):
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_directory(target: str | os.PathLike) -> Iterator[Path]:
    """A fresh temporary folder to fill; on success it replaces ``target`` (a folder) as a whole."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=_temporary_name(target), suffix=TEMPORARY_SUFFIX, dir=target.parent))
    try:
        yield tmp
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


_LOCKS_HELD: set[str] = set()  # the lock files this process holds (real paths): see exclusive_lock
_LOCKS_GUARD = threading.Lock()


@contextlib.contextmanager
def exclusive_lock(path: str | os.PathLike, busy: str, *, names: str | os.PathLike | None = None) -> Iterator[None]:
    """Hold an exclusive lock on ``path`` (created if missing) for the ``with`` block; raise if another run has it.

    It is a POSIX record lock (``fcntl.lockf``), which belongs to the process that took it: processes it
    forks (a worker pool) do not inherit it, and the kernel drops it the moment its owner dies, even by
    ``kill -9``, so a rerun never waits for a stale lock or needs one removed by hand. (A ``flock`` lock
    belongs to the open file instead, and lives on in every child that inherited the descriptor.) Record
    locks do not exclude the process's own threads, and closing any handle on the file drops them, so
    this process's held locks are also kept in a set, checked before the file is opened. The owner's pid
    is written into the file for the error. ``busy`` is the error's message and ``names`` the file or
    folder it names (default ``path``).
    """
    path = Path(path)
    where = str(names if names is not None else path)
    path.parent.mkdir(parents=True, exist_ok=True)
    key = os.path.realpath(path)
    with _LOCKS_GUARD:
        if key in _LOCKS_HELD:
            raise GideonError(f"{busy} (this process, {os.getpid()})", file=where)
        _LOCKS_HELD.add(key)
    try:
        with path.open("a+", encoding="utf-8") as handle:
            try:
                fcntl.lockf(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB, 0, 0, os.SEEK_SET)
            except OSError:  # EACCES or EAGAIN: a live process holds it
                handle.seek(0)
                owner = handle.read().strip()
                raise GideonError(f"{busy} (process {owner})" if owner.isdigit() else busy, file=where) from None
            try:
                handle.seek(0)
                handle.truncate()
                handle.write(f"{os.getpid()}\n")
                handle.flush()
                yield
            finally:
                fcntl.lockf(handle.fileno(), fcntl.LOCK_UN, 0, 0, os.SEEK_SET)
    finally:
        with _LOCKS_GUARD:
            _LOCKS_HELD.discard(key)


class JsonLines:
    """An append-only JSON-lines file (see the module docstring).

    ``sort_keys`` and ``default`` are passed to :func:`json.dumps` for every line.
    """

    def __init__(
        self, path: str | os.PathLike, *, sort_keys: bool = False, default: Callable[[Any], Any] | None = None
    ) -> None:
        self.path = Path(path)
        self.sort_keys = sort_keys
        self.default = default
        self.torn = False
        """Whether the last :meth:`read` found a last line without its newline (and left it out)."""
        self._handle: IO[str] | None = None

    def read(self, *, strict: bool = False) -> Iterator[tuple[int, Any]]:
        """``(line number, value)`` of every complete line, in order (nothing when the file is missing).

        A complete line that is not JSON is skipped, or with ``strict`` raises
        :class:`GideonError` at its file and line.
        """
        self.torn = False
        if not self.path.is_file():
            return
        with self.path.open("r", encoding="utf-8") as handle:
            for number, line in enumerate(handle, 1):
                if not line.endswith("\n"):
                    self.torn = True
                    return
                try:
                    value = json.loads(line)
                except json.JSONDecodeError as exc:
                    if strict:
                        raise GideonError(f"not a JSON line ({exc.msg})", file=str(self.path), line=number) from None
                    continue
                yield number, value

    def entries(self) -> Iterator[dict]:
        """The JSON objects of the complete lines, in order (other values and bad lines skipped)."""
        return (value for _, value in self.read() if isinstance(value, dict))

    def cut_torn_tail(self) -> bool:
        """Cut a torn last line off the file (fsynced); whether there was one."""
        if not self.path.is_file():
            return False
        size = self.path.stat().st_size
        if size == 0:
            return False
        with self.path.open("r+b") as handle:
            handle.seek(size - 1)
            if handle.read(1) == b"\n":
                return False
            handle.seek(0)
            keep = handle.read().rfind(b"\n") + 1
            handle.truncate(keep)
            handle.flush()
            os.fsync(handle.fileno())
        return True

    def append(self, value: Any) -> None:
        """Write ``value`` as one line and return once it is on the disk."""
        if self._handle is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.cut_torn_tail()
            self._handle = self.path.open("a", encoding="utf-8")
        self._handle.write(json.dumps(value, sort_keys=self.sort_keys, default=self.default) + "\n")
        self._handle.flush()
        os.fsync(self._handle.fileno())

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None

    def __enter__(self) -> JsonLines:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
