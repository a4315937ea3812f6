"""The state constraint's compiled inner loops: built on first use, cached, optional.

``_native.c`` is compiled with the C compiler Python itself was built with into a
per-user cache (``$GIDEON_CD_CACHE`` or ``~/.cache/gideon-cd``), keyed by the source's
hash and the interpreter, so one machine compiles it once (a fraction of a second) and
every later process just imports it. Why compiled: inside ``generate`` each processor
call starts with the CPU caches cold from the forward pass, and at a 150,000-token
vocabulary the numpy conversions and fancy indexing alone cost more than the 50 µs a
token the constraint may take; the C functions touch a few cache lines instead.

Nothing depends on it: without a compiler, when the build fails, or with
``GIDEON_CD_NATIVE=0``, :func:`native` returns ``None`` and the processor runs its
pure-Python path, which gives the same masks (the tests check both).
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import shlex
import subprocess
import sys
import sysconfig
import tempfile
import threading
from pathlib import Path
from types import ModuleType

_SOURCE = Path(__file__).with_name("_native.c")
_NAME = "_gideon_native"
_LOCK = threading.Lock()
_loaded: ModuleType | None = None
_tried = False


def cache_dir() -> Path:
    """Where compiled modules are kept (``$GIDEON_CD_CACHE/native`` or ``~/.cache/gideon-cd/native``)."""
    root = os.environ.get("GIDEON_CD_CACHE") or Path.home() / ".cache" / "gideon-cd"
    return Path(root) / "native"


def enabled() -> bool:
    """False when ``GIDEON_CD_NATIVE`` is set to 0/false/no/off."""
    return os.environ.get("GIDEON_CD_NATIVE", "1").strip().lower() not in {"0", "false", "no", "off"}


def _module_path() -> Path:
    digest = hashlib.sha256(_SOURCE.read_bytes()).hexdigest()[:16]
    suffix = sysconfig.get_config_var("EXT_SUFFIX") or ".so"
    return cache_dir() / f"{sys.implementation.cache_tag}-{digest}" / f"{_NAME}{suffix}"


def build(target: Path) -> None:
    """Compile the extension to ``target`` (written to a temporary file first, then renamed).

    Raises ``OSError`` or ``subprocess.CalledProcessError`` when no compiler works.
    """
    compiler = shlex.split(sysconfig.get_config_var("CC") or "cc")
    include = sysconfig.get_paths()["include"]
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".build-", suffix=target.suffix, dir=target.parent)
    os.close(fd)
    try:
        command = [*compiler, "-O2", "-shared", "-fPIC", f"-I{include}", str(_SOURCE), "-o", tmp]
        subprocess.run(command, check=True, capture_output=True, timeout=120)
        os.replace(tmp, target)  # atomic: a concurrent process sees the old file or the whole new one
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _load(path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(_NAME, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def native() -> ModuleType | None:
    """The compiled module, building it on first use; ``None`` when disabled or unbuildable."""
    global _loaded, _tried
    if not enabled():
        return None
    if _tried:
        return _loaded
    with _LOCK:
        if not _tried:
            try:
                path = _module_path()
                if not path.is_file():
                    build(path)
                _loaded = _load(path)
            except (OSError, ImportError, subprocess.SubprocessError):
                _loaded = None  # no compiler or no headers: the pure-Python path serves
            _tried = True
    return _loaded
