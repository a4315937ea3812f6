"""Where the committed test fixtures live, for every test module whatever its folder."""

from __future__ import annotations

from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]
FIXTURES = TESTS / "fixtures"
CORE_FIXTURES = FIXTURES / "core"
DPGC_FIXTURES = FIXTURES / "dpgc"
