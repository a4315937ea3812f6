"""One BLAS thread while the lite runtime computes: numpy's OpenBLAS limited for the time of a forward pass.

Why: the lite runtime's products are tiny (the bundled model is 6 layers of width 192), and
OpenBLAS splits each over every core. On an idle machine that gains nothing; on a busy one
each product waits for a second core, and a plan took 12-14 s instead of 1.25 s (2 cores
under load, 2026-12-24; ``bench/results/default_path/notes.md``). The CLI sets
``$OPENBLAS_NUM_THREADS`` before numpy loads; a library cannot, so :func:`one_blas_thread`
sets OpenBLAS's count to one while a lite forward pass runs and restores it when the last
pass running leaves. OpenBLAS's count is process-wide, so numpy code of other threads runs
one BLAS thread for that time too; nothing changes outside those times. A count the
environment chooses (``$OPENBLAS_NUM_THREADS`` or ``$OMP_NUM_THREADS``) is kept, and a numpy
without OpenBLAS is left as it is.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import glob
import os
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

_SYMBOLS = (  # (set, get) of the OpenBLAS builds numpy ships or links
    ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
    ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
    ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
    ("openblas_set_num_threads", "openblas_get_num_threads"),
)
_ENVIRONMENT = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")
_lock = threading.Lock()
_holders = 0  # forward passes running under the limit
_saved: int | None = None  # OpenBLAS's count before the first of them


@functools.cache
def _openblas() -> tuple[Callable[[int], None], Callable[[], int]] | None:
    """OpenBLAS's set and get functions of the library numpy loaded (``None``: not found, or not OpenBLAS)."""
    import numpy

    if any(os.environ.get(name, "").strip() for name in _ENVIRONMENT):
        return None  # the environment chose a count: keep it
    for path in _loaded_openblas(Path(numpy.__file__).parent):
        try:
            library = ctypes.CDLL(path)
        except OSError:
            continue
        for set_name, get_name in _SYMBOLS:
            setter, getter = getattr(library, set_name, None), getattr(library, get_name, None)
            if setter is not None and getter is not None:
                setter.argtypes, setter.restype, getter.restype = [ctypes.c_int], None, ctypes.c_int
                return setter, getter
    return None


def _loaded_openblas(numpy_dir: Path) -> Iterator[str]:
    """Paths of OpenBLAS libraries in this process: those numpy bundles, then any the process has mapped."""
    yield from sorted(glob.glob(str(numpy_dir.parent / "numpy.libs" / "*openblas*")))
    yield from sorted(glob.glob(str(numpy_dir / ".dylibs" / "*openblas*")))
    with contextlib.suppress(OSError):
        maps = Path("/proc/self/maps").read_text()
        yield from sorted({line.split()[-1] for line in maps.splitlines() if "openblas" in line and "/" in line})


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """OpenBLAS on one thread inside (the count restored when the last holder leaves); see the module docstring."""
    global _holders, _saved
    api = _openblas()
    if api is None:
        yield
        return
    setter, getter = api
    with _lock:
        if _holders == 0:
            _saved = getter()
            if _saved != 1:
                setter(1)
        _holders += 1
    try:
        yield
    finally:
        with _lock:
            _holders -= 1
            if _holders == 0 and _saved is not None and _saved != 1:
                setter(_saved)


def with_one_blas_thread(method: Callable) -> Callable:
    """``method`` run inside :func:`one_blas_thread`."""

    @functools.wraps(method)
    def limited(*args, **kwargs):
        with one_blas_thread():
            return method(*args, **kwargs)

    return limited
