"""Shared test fixtures (keep small and additive: others append theirs below)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

from tests.helpers.paths import CORE_FIXTURES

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
    """The read-only joint-bar reference data; tests using it skip cleanly where it is absent."""
    if not (REFERENCE / "domains" / "domain_m_0.pddl").is_file():
        pytest.skip(f"reference data not found at {REFERENCE}")
    return REFERENCE


@pytest.fixture(scope="module")
def one_torch_thread():
    """Tiny models run many small ops: one torch thread avoids oversubscribing the shared cores."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
