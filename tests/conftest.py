"""Shared test fixtures (keep small and additive: others append theirs below)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

from gideon_cd.lm.workers import ONE_THREAD_ENV
from tests.helpers.paths import CORE_FIXTURES

# The suite runs as two processes (-n 2) on two cores: a BLAS or OpenMP pool of one thread per
# core in each would oversubscribe them (a lite-runtime test ran 3x slower in the suite than
# alone). Set here, before numpy or torch is first imported; the servers and workers the tests
# start inherit it. Tests that need other counts pass them explicitly.
for _variable, _value in ONE_THREAD_ENV.items():  # what plan_many's worker processes get
    os.environ.setdefault(_variable, _value)

# CI runs the property tests on fixed examples, so a landing never depends on a lucky draw;
# local runs keep exploring new ones (and hypothesis replays any failure it found).
settings.register_profile("ci", derandomize=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


# CI checks the project out beside shared/ (../shared relative to the checkout).
REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference" / "joint-bar"


@pytest.fixture(scope="session")
def core_fixtures() -> Path:
    """``tests/fixtures/core``: small domains and a few committed joint-bar problems and plans."""
    return CORE_FIXTURES


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    """The read-only joint-bar reference data beside the checkout (``../shared``).

    A developer's machine without it skips the tests that need it; CI (``CI`` set) has it
    by construction, so there its absence fails those tests instead of silently passing them.
    """
    if not (REFERENCE / "domains" / "domain_m_0.pddl").is_file():
        message = f"reference data not found at {REFERENCE}"
        if os.environ.get("CI"):
            pytest.fail(f"{message} (CI must have ../shared beside the checkout)")
        pytest.skip(message)
    return REFERENCE


@pytest.fixture(scope="module")
def one_torch_thread():
    """Tiny models run many small ops: one torch thread avoids oversubscribing the shared cores."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
