"""Torch's thread count for the commands that own their process (``plan``, ``serve``, ``bench``).

The default is one intra-op thread. The models gideon-cd runs on a CPU are small
(the bundled one: 6 layers of width 192), so one decoding step is a chain of tiny
matrix products: splitting each over threads costs more in synchronisation than it
gains, and on a shared machine (2 cores here, with training or benchmarks beside)
spinning OpenMP threads that wait for a busy core make it much slower: planning
15 steps with the bundled model took 0.8 s with 1 thread and 24 s with 2 while a
training job ran (``bench/startup.py`` records the measurement it makes).
``--threads`` or ``$OMP_NUM_THREADS`` choose otherwise, e.g. for a large model on an
idle many-core machine. Library code never calls this: it is process-wide.
"""

from __future__ import annotations

import argparse
import os

DEFAULT_THREADS = 1


def add_threads_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help=f"torch CPU threads (default $OMP_NUM_THREADS, else {DEFAULT_THREADS}: small models run fastest on one)",
    )


def chosen_threads(requested: int | None) -> int:
    """``requested`` (``--threads``), else ``$OMP_NUM_THREADS``, else :data:`DEFAULT_THREADS`."""
    from gideon_cd.errors import GideonError

    if requested is not None and requested < 1:
        raise GideonError(f"--threads must be >= 1, got {requested}")
    return requested or _env_threads() or DEFAULT_THREADS


def use_torch_threads(requested: int | None) -> int:
    """Set torch's intra-op threads to :func:`chosen_threads`."""
    threads = chosen_threads(requested)
    import torch

    torch.set_num_threads(threads)
    return threads


def use_blas_threads(requested: int | None) -> int:
    """Before numpy is first imported: its BLAS's thread count, chosen as :func:`use_torch_threads` chooses.

    The lite runtime (:mod:`gideon_cd.lm.lite`) runs the model through numpy, whose
    OpenBLAS reads ``$OPENBLAS_NUM_THREADS`` once, when it loads; a value already set
    in the environment is kept.
    """
    threads = chosen_threads(requested)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", str(threads))
    return threads


def _env_threads() -> int | None:
    value = os.environ.get("OMP_NUM_THREADS", "").strip()
    return int(value) if value.isdigit() and int(value) > 0 else None
